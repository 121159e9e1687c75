"""Fill the kernel cache: compile the kernels the simulations use (see ``_jit.ensure_compiled``).

Run as ``python -m vertexflow._warmup STAGE MARKER [EARLIER_MARKERS ...]`` by
``ensure_compiled``, with the cache directory in ``NUMBA_CACHE_DIR``. It goes through the same
entry points with the same argument types as real runs. Stage 1: a tiny driven run on the
sphere through the runner (relaxation, driving, recording, snapshots, T1s). Stage 2, after
loading the entry points of stage 1 from the cache as every process does: a collapse-tension
measurement (FIRE and overdamped relaxations) and the settling of a snapshot to rest on the
sphere, the same on the flat box after a driven run there, tiny quasistatic runs on both, and
the uniform shear of the sheared box (a quasistatic strain step and a driven shear), and the
implicit steps of a slowly driven tissue.
The two stages together are the one filling order of the kernels. It writes the entry points
it called, in order, to MARKER (``_jit.write_entries``): the marker of a complete stage.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path


def _driven(geometry: str, where: Path):
    from .runs.config import make_config
    from .runs.io import open_run
    from .runs.runner import run_simulation

    cfg = make_config(geometry=geometry, n_cells=20, v=0.05, until=0.5, relax=1.0, dt=0.01, seed=1,
                      snapshot_every=5.0)
    return open_run(run_simulation(cfg, where / geometry, checkpoint_every=1e9))


def _at_rest(run) -> None:
    import numpy as np

    from .drivers.collapse import CollapseTension, NoRestError, settle
    from .drivers.minimise import Relaxation

    try:  # compiles the collapse kernels; whether this tiny network collapses is no matter
        CollapseTension(run.state(0), bonds=[0], df_step=0.05, df_tol=0.01, max_steps=200).run()
    except RuntimeError:
        pass
    state = run.state(0)
    Relaxation(state, method="overdamped", max_steps=20)(np.ascontiguousarray(state.vertices).copy(), 0, 0.01)
    try:
        settle(state, kappa=0.01, dt=0.01, max_time=1.0, chunk_time=0.5)
    except NoRestError:
        pass


def _sheared() -> None:
    """The uniform shear: a quasistatic strain step and a driven shear (stress, records, T1s)."""
    from .drivers import shear as sh
    from .engine.mesh import periodic_tissue

    t = sh.sheared_tissue(periodic_tissue(20, 1))
    sh.QuasistaticShear(t, delta_gamma=0.01, max_steps=200).step()
    sim = sh.DrivenShear(t, shear_rate=0.05, dt=0.01, record_stride=5)
    sim.record()
    sim.advance(50)


def _implicit() -> None:
    """The implicit steps (``engine.implicit``): a relaxed tiny tissue driven slowly, so that implicit
    steps are taken and every kernel of theirs is called, on the sphere and the flat box."""
    from .engine.mesh import periodic_tissue, sphere_tissue
    from .engine.simulation import Simulation

    for t in (sphere_tissue(20, 1, points="lloyd"), periodic_tissue(20, 1, points="lloyd")):
        sim = Simulation(t, kappa=0.01, v=1e-4, dt=0.01, l_T1=0.002, record_stride=200, dt_cap=0.09,
                         implicit_tol=1e-4)
        try:
            sim.advance(4000, active=False)
            sim.advance(2000)
        except Exception:  # whether this tiny tissue stays whole is no matter: its kernels are compiled
            pass


def main(argv: list[str]) -> None:
    os.environ.setdefault("VERTEXFLOW_WARMING", "1")  # this process is the one that compiles
    from .engine import _jit

    stage, mark, earlier = int(argv[0]), Path(argv[1]), [Path(a) for a in argv[2:]]
    for m in earlier:  # what every process that needs this stage has loaded before it
        entries = _jit._read_entries(m)
        if entries is None:
            raise SystemExit(f"the earlier stage's marker {m} is missing")
        _jit._preload(entries)
    _jit._recording = True

    from .runs.config import make_config
    from .runs.runner import run_simulation

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if stage == 1:
            _driven("sphere", tmp)
        elif stage == 2:
            _at_rest(_driven("sphere", tmp))  # its driven-run kernels are loaded: only the rest compiles
            _at_rest(_driven("periodic", tmp))
            for geometry in ("sphere", "periodic"):  # after the driven runs: they load their kernels first
                cfg = make_config(geometry=geometry, n_cells=20, driver="quasistatic", delta=0.05, until=0.1,
                                  relax=1.0, dt=0.01, seed=1)
                run_simulation(cfg, tmp / f"qs-{geometry}", checkpoint_every=1e9)
            _sheared()
            _implicit()
        else:
            raise SystemExit(f"no stage {stage}: there are {len(_jit.STAGES)}")
    _jit.write_entries(mark)


if __name__ == "__main__":
    main(sys.argv[1:])
