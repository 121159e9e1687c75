"""A sphere tissue with one centroid triangle tilted past ``geometry.TILT``: the area's blend."""

import numpy as np

import vertexflow as vf
from vertexflow.engine.geometry import TILT


def triangle_tilts(t, c: int) -> tuple[np.ndarray, np.ndarray]:
    """(s, |c|) of cell ``c``'s centroid triangles: orientation ``c.n / |c|`` and size."""
    x = t.vertices[t.cell_vertices[c, :t.cell_sides[c]]]
    xc = x.mean(axis=0)
    n = xc / np.linalg.norm(xc)
    a = x - xc
    cr = np.cross(a, np.roll(a, -1, axis=0))
    r = np.linalg.norm(cr, axis=1)
    return cr @ n / r, r


def pull_vertex(t, f: float, seed: int = 11):
    """``t`` (a sphere tissue) with the first vertex of its cell with most sides moved the
    fraction ``f`` of the way to the cell's centre; returns (tissue, cell)."""
    c = int(np.argmax(t.cell_sides))
    cv = t.cell_vertices[c, :t.cell_sides[c]]
    v = int(cv[0])
    centre = t.geometry.put_back(t.vertices[cv].mean(axis=0))
    out = t.copy()
    out.vertices[v] = t.geometry.put_back((1 - f) * t.vertices[v] + f * centre)
    return out, c


def tilted_sphere(seed: int = 11, n_cells: int = 40):
    """A sphere tissue whose cell ``c`` has a triangle with ``|s| < TILT`` and finite ``|c|``
    (a vertex near its cell's centre: on the sphere that triangle turns edge-on)."""
    t, c = pull_vertex(vf.sphere_tissue(n_cells, seed, numbering="voronoi"), 1.05)
    s, r = triangle_tilts(t, c)
    assert np.abs(s).min() < TILT and r[np.argmin(np.abs(s))] > 0.05
    return t
