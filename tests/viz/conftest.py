"""Fixtures for the visualisation tests: a fake run object and a flat periodic tissue.

``FakeRun`` has the interface of the object ``vertexflow.open_run`` returns (``config``,
``series``, ``events``, ``n_snapshots``, ``snapshot_times``, ``state(i)``), built from
``sphere_tissue`` with perturbed positions and made-up series and events.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pandas as pd
import pytest
import xarray as xr
from scipy.spatial import Voronoi

from vertexflow import PeriodicBox, Tissue, sphere_tissue, validate
from vertexflow.engine.mesh import build_topology


def perturbed(tissue: Tissue, rng: np.random.Generator, amplitude: float) -> Tissue:
    """A copy of ``tissue`` with vertices moved by tangential noise of size ``amplitude``."""
    out = tissue.copy()
    g = out.geometry
    x = out.vertices + g.tangent(out.vertices, rng.normal(scale=amplitude, size=out.vertices.shape))
    out.vertices = g.put_back(x)
    p = g.tangent(out.centres(), out.polarity)
    out.polarity = p / np.linalg.norm(p, axis=1, keepdims=True)
    return out


class FakeRun:
    """Stand-in for a run object: ``n`` snapshots of a slowly wandering spherical tissue."""

    def __init__(self, n_cells: int = 60, n_snapshots: int = 5, seed: int = 2, v: float = 0.01):
        rng = np.random.default_rng(seed)
        base = sphere_tissue(n_cells, seed)
        self.config = {"n_cells": n_cells, "v": v, "kappa": 0.01, "seed": seed, "geometry": "sphere"}
        self.snapshot_times = np.linspace(0.0, 10.0, n_snapshots)
        self._states = []
        t = base
        for k in range(n_snapshots):
            t = perturbed(t, rng, 0.03) if k else t.copy()
            t.traction = 0.01 * k * rng.normal(1.0, 1.0, n_cells)
            validate(t)
            self._states.append(t)
        time = np.linspace(0.0, 10.0, 201)
        vt = v * time
        F = 0.05 * (1 - np.exp(-time / 3.0)) - 0.004 * (time > 6.0)
        self.series = xr.Dataset(
            {"F": ("time", F), "vt": ("time", vt), "W": ("time", 1.0 + 0.0 * time),
             "n_t1": ("time", (time > 6.0).cumsum()), "mean_speed": ("time", np.gradient(F))},
            coords={"time": time})
        rows = []
        for step, tt in enumerate([1.0, 6.2, 6.3, 9.9]):
            cells = rng.choice(n_cells, 4, replace=False)
            rows.append(dict(time=tt, step=100 * step, bond=int(rng.integers(3 * (n_cells - 2))),
                             cell_P=cells[0], cell_Q=cells[1], cell_A=cells[2], cell_B=cells[3],
                             phase=1))
        self.events = pd.DataFrame(rows)

    @property
    def n_snapshots(self) -> int:
        return len(self._states)

    def state(self, i: int) -> Tissue:
        return self._states[i].copy()


def periodic_tissue(n_cells: int = 40, seed: int = 0) -> Tissue:
    """Periodic Voronoi tissue of ``n_cells`` random points in the square box of area N."""
    rng = np.random.default_rng(seed)
    box = PeriodicBox.for_cells(n_cells)
    L = box.Lx
    pts = rng.uniform(0, L, size=(n_cells, 2))
    tiles = np.array([(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1)], float) * L
    allpts = (pts[None, :, :] + tiles[:, None, :]).reshape(-1, 2)
    vor = Voronoi(allpts)
    centre_tile = 4  # (0, 0)
    keys: dict[tuple[int, int], int] = {}
    verts = []
    cells = []
    for c in range(n_cells):
        region = vor.regions[vor.point_region[centre_tile * n_cells + c]]
        poly = vor.vertices[region]
        cell = []
        for x in poly:
            w = np.mod(x, L)
            key = tuple(np.round(w / L * 1e7).astype(int) % 10**7)
            if key not in keys:
                keys[key] = len(verts)
                verts.append(w)
            cell.append(keys[key])
        cell = np.asarray(cell)
        a = poly - poly.mean(axis=0)
        if np.sum(a[:, 0] * np.roll(a[:, 1], -1) - a[:, 1] * np.roll(a[:, 0], -1)) < 0:
            cell = cell[::-1]
        cells.append(cell)
    X = np.zeros((len(verts), 3))
    X[:, :2] = verts
    cv, cs, vc, bonds, vb = build_topology(cells, X.shape[0])
    ang = rng.uniform(0, 2 * np.pi, n_cells)
    pol = np.stack([np.cos(ang), np.sin(ang), 0 * ang], axis=1)
    t = Tissue(X, cv, cs, vc, bonds, vb, pol, rng.normal(0.02, 0.02, n_cells), box)
    validate(t)
    return t


@pytest.fixture
def fake_run():
    return FakeRun()


@pytest.fixture
def flat_tissue():
    return periodic_tissue()
