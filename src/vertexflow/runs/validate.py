"""The full validator of a run's state (``--check-every``): finite, on its surface, valid
tables, every cell positively oriented and simple."""

from __future__ import annotations

import numpy as np

from ..errors import TopologyError, UnstableError, at_step
from ..engine.mesh import validate
from ..engine.simulation import Simulation


def check_state(sim: Simulation) -> None:
    """The full validator (``--check-every``): finite state, vertices on the sphere, topology
    invariants (``mesh.validate``), every cell positively oriented and not self-intersecting.

    Raises ``UnstableError`` (geometry) or ``TopologyError`` (tables) naming the step and the
    vertex, cell or invariant.
    """
    t = sim.tissue
    at = dict(step=sim.step, time=sim.time, dt=sim.dt)  # where every stop below is found
    for name in ("vertices", "polarity", "traction"):
        a = getattr(t, name)
        bad = ~np.isfinite(a.reshape(len(a), -1)).all(axis=1)
        if bad.any():
            what = "vertex" if name == "vertices" else "cell"
            k = int(np.flatnonzero(bad)[0])
            raise UnstableError(what=f"non-finite {name} of {what} {k}", cause="nonfinite", **{what: k}, **at)
    dev, m = t.geometry.manifold_error(t.vertices)
    if dev > 1e-9:
        raise UnstableError(what=f"vertex {m} left the {t.geometry.name} (relative distance {dev:.3g})",
                            vertex=m, **at)
    try:
        validate(t, geometry=False)
    except TopologyError as err:
        raise TopologyError(f"{err} {at_step(sim.step, sim.time)}") from None
    sa = t.signed_areas()
    if np.any(sa <= 0):
        c = int(np.argmin(sa))
        raise UnstableError(what=f"cell {c} inverted (signed area {sa[c]:.3g})", cause="crushed", cell=c, **at)
    bad = _self_intersecting(t)
    if len(bad):
        c = int(bad[0])
        raise UnstableError(what=f"cell {c} self-intersects", cause="crushed", cell=c, **at)


def _self_intersecting(t) -> np.ndarray:
    """Cells (sorted) two of whose non-adjacent sides cross, in the tangent plane at the centre."""
    cv, m = t.cell_vertices, t.cell_sides.astype(np.int64)
    N, ms = cv.shape
    ms = int(m.max())
    cv = cv[:, :ms]
    valid = np.arange(ms)[None, :] < m[:, None]
    x = t.vertices[np.where(valid, cv, cv[:, :1])]                      # (N, ms, 3)
    y = t.geometry.displacement(x[:, :1], x)
    mean = (y * valid[..., None]).sum(axis=1) / m[:, None]
    y = y - mean[:, None, :]
    n = t.geometry.normal(x[:, 0] + mean)
    e1 = y[:, 0] - (y[:, 0] * n).sum(axis=1, keepdims=True) * n
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(n, e1)
    p = np.stack([(y * e1[:, None]).sum(axis=2), (y * e2[:, None]).sum(axis=2)], axis=2)  # (N, ms, 2)
    idx = np.arange(N)
    bad = np.zeros(N, dtype=bool)

    def point(k):
        return p[idx, k % m]

    def cross(o, a, b):
        return (a[:, 0] - o[:, 0]) * (b[:, 1] - o[:, 1]) - (a[:, 1] - o[:, 1]) * (b[:, 0] - o[:, 0])

    for a in range(ms):
        for b in range(a + 2, ms):
            use = (b < m) & ~((a == 0) & (b == m - 1))
            if not use.any():
                continue
            p1, p2, q1, q2 = point(a), point(np.full(N, a + 1)), point(np.full(N, b)), point(np.full(N, b) + 1)
            d1, d2 = cross(q1, q2, p1), cross(q1, q2, p2)
            d3, d4 = cross(p1, p2, q1), cross(p1, p2, q2)
            bad |= use & (d1 * d2 < 0) & (d3 * d4 < 0)
    return np.flatnonzero(bad)
