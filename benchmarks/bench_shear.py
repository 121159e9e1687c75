"""The step of the driven shear against the step of the flat box, timed in the same run.

    python benchmarks/bench_shear.py [N ...]        (default 400 1600 6400)

For each size: one relaxed flat tissue; the random-traction step on the flat box
(``Simulation``, ``v = 1e-3``) and the driven shear's step on the same tissue in the sheared box
(``drivers.shear.DrivenShear``, ``shear_rate = 1e-3``), both serial, fixed steps ``dt = 0.02``,
timed alternately (``REPEATS`` rounds of ``STEPS`` steps each, after a warm-up), best round of
each. The goal: a sheared-box step at most 1.1 times a flat-box step (benchmarks/README.md).
"""

import dataclasses
import sys
import time

import numpy as np

import vertexflow as vf
from vertexflow.drivers import shear as sh
from vertexflow.engine.simulation import Simulation

REPEATS = 5


def _steps(n: int) -> int:
    return max(200, int(2e6 / n))


def _time(sim, steps: int) -> float:
    t0 = time.perf_counter()
    sim.advance(steps)
    return (time.perf_counter() - t0) / steps


def main(argv: list[str]) -> None:
    sizes = [int(a) for a in argv] or [400, 1600, 6400]
    print(f"{'N':>6} {'flat step (us)':>15} {'sheared step (us)':>18} {'ratio':>6}")
    for n in sizes:
        t = sh.QuasistaticShear(sh.sheared_tissue(vf.periodic_tissue(n, 1, points="lloyd", lloyd_steps=3)),
                                max_steps=20_000)
        t.relax()
        box = t.tissue
        # the same network in the plain box (the relaxation left the strain at 0)
        flat = dataclasses.replace(box.copy(), geometry=vf.PeriodicBox(box.geometry.Lx, box.geometry.Ly))
        a = Simulation(flat, kappa=0.01, v=1e-3, dt=0.02, l_T1=0.002, record_stride=50)
        b = sh.DrivenShear(box, shear_rate=1e-3, dt=0.02, record_stride=50)
        steps = _steps(n)
        a.advance(steps // 4), b.advance(steps // 4)  # warm-up
        ta, tb = [], []
        for _ in range(REPEATS):
            ta.append(_time(a, steps))
            tb.append(_time(b, steps))
        fa, fb = min(ta) * 1e6, min(tb) * 1e6
        print(f"{n:>6} {fa:>15.1f} {fb:>18.1f} {fb / fa:>6.3f}   (median ratio {np.median(np.array(tb) / np.array(ta)):.3f})")


if __name__ == "__main__":
    main(sys.argv[1:])
