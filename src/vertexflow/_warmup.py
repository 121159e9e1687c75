"""Fill the kernel cache: compile every kernel the simulations use (see ``_jit.ensure_compiled``).

Run as ``python -m vertexflow._warmup`` by ``ensure_compiled``, with the cache directory in
``NUMBA_CACHE_DIR``. It goes through the same entry points with the same argument types as
real runs: tiny runs on both geometries through the runner (relaxation, driving, recording,
snapshots, T1s), a collapse-tension measurement (FIRE and overdamped relaxations), the
settling of a snapshot to rest, and tiny quasistatic runs. With a path argument it writes there
the entry points it called, in order (``_jit.write_entries``): the marker of a complete cache.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path


def main() -> None:
    os.environ.setdefault("VERTEXFLOW_WARMING", "1")  # this process is the one that compiles
    import numpy as np

    from . import _jit

    _jit._recording = True

    from .collapse import CollapseTension, NoRestError, settle
    from .minimise import Relaxation
    from .config import make_config
    from .io import open_run
    from .runner import run_simulation

    with tempfile.TemporaryDirectory() as tmp:
        for geometry in ("sphere", "periodic"):
            cfg = make_config(geometry=geometry, n_cells=20, v=0.05, until=0.5, relax=1.0, dt=0.01, seed=1,
                              snapshot_every=5.0)
            run = open_run(run_simulation(cfg, Path(tmp) / geometry, checkpoint_every=1e9))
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
        for geometry in ("sphere", "periodic"):  # after the driven runs: they load their kernels first
            cfg = make_config(geometry=geometry, n_cells=20, driver="quasistatic", delta=0.05, until=0.1,
                              relax=1.0, dt=0.01, seed=1)
            run_simulation(cfg, Path(tmp) / f"qs-{geometry}", checkpoint_every=1e9)
    if len(sys.argv) > 1:
        _jit.write_entries(Path(sys.argv[1]))


if __name__ == "__main__":
    main()
