"""A flat periodic honeycomb tissue for tests of the geometry-independent code."""

import numpy as np

from vertexflow.engine.geometry import PeriodicBox
from vertexflow.engine.mesh import Tissue, build_topology


def honeycomb(nx: int, ny: int, noise: float = 0.0, seed: int = 0, Lambda: float = 0.1) -> Tissue:
    """Hexagonal cells of unit area on an nx x ny periodic lattice (ny even), vertices jittered."""
    assert ny % 2 == 0
    a = np.sqrt(2.0 / (3.0 * np.sqrt(3.0)))  # hexagon side for unit area
    w = np.sqrt(3.0) * a
    Lx, Ly = nx * w, ny * 1.5 * a
    box = PeriodicBox(Lx, Ly)
    centres = np.array([[(i + 0.5 * (j % 2)) * w, j * 1.5 * a] for j in range(ny) for i in range(nx)])
    angles = np.pi / 6 + np.arange(6) * np.pi / 3
    corners = a * np.stack([np.cos(angles), np.sin(angles), np.zeros(6)], axis=1)
    verts: list[np.ndarray] = []
    cells = []
    for c in centres:
        cell = []
        for k in range(6):
            p = box.put_back(np.array([c[0], c[1], 0.0]) + corners[k])
            for idx, q in enumerate(verts):
                if np.linalg.norm(box.displacement(q, p)) < 1e-6:
                    cell.append(idx)
                    break
            else:
                verts.append(p)
                cell.append(len(verts) - 1)
        cells.append(np.array(cell))
    X = np.array(verts)
    rng = np.random.default_rng(seed)
    X[:, :2] += noise * rng.normal(size=(len(X), 2))
    X = box.put_back(X)
    cv, cs, vc, bonds, vb = build_topology(cells, len(X))
    n = len(cells)
    phi = rng.uniform(0, 2 * np.pi, n)
    pol = np.stack([np.cos(phi), np.sin(phi), np.zeros(n)], axis=1)
    return Tissue(X, cv, cs, vc, bonds, vb, pol, np.zeros(n), box, Lambda=Lambda)
