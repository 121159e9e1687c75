"""Five reference trajectories, bit for bit.

A restructuring of the engine must change no result. Each case runs a short run through the
public API and hashes (SHA-256) its final vertices, tractions and T1 table. The hashes are
recorded per CPU model and instruction set, because the compiled kernels are built for the host
CPU with reassociation allowed, so another CPU may round differently and still be right. On a CPU
without recorded hashes the test skips and says how to record them:

    python tests/test_trajectories.py --record

Recording is for a change that is *meant* to change results (and bumps the version); a
refactoring must pass with the hashes as they are.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).parent
HASHES = HERE / "data" / "trajectory_hashes.json"
AUTHORS = HERE / "data" / "topospam" / "random100v0.txt"

#: name -> RunConfig values; every case a few seconds once the kernels are compiled.
CASES: dict[str, dict] = {
    "sphere-driven": dict(n_cells=60, seed=3, v=1e-2, relax=3.0, until=4.0, record_every=0.5,
                          snapshot_every=100.0),
    "flat-driven": dict(geometry="periodic", n_cells=64, seed=2, v=1e-2, relax=3.0, until=4.0,
                        record_every=0.5, snapshot_every=100.0),
    "authors-tissue": dict(conventions="authors", initial_file=str(AUTHORS), initial_format="topospam",
                           v=1e-2, relax=2.0, until=4.0, record_every=0.5, snapshot_every=100.0),
    "sphere-adaptive": dict(n_cells=60, seed=5, v=1e-2, relax=3.0, until=4.0, record_every=0.5,
                            snapshot_every=100.0, dt_mode="adaptive"),
    "sphere-quasistatic": dict(n_cells=40, seed=1, driver="quasistatic", delta=0.5, until=15.0,
                               relax=2.0, snapshot_every=100.0),
}


def cpu_key() -> str:
    """The host CPU model and its feature string, as the compiler sees them."""
    import llvmlite.binding as llvm

    feats = llvm.get_host_cpu_features().flatten()
    return f"{llvm.get_host_cpu_name()}-{hashlib.sha256(feats.encode()).hexdigest()[:12]}"


def trajectory_hash(name: str, out: Path) -> str:
    """Run case ``name`` into ``out`` and hash its last snapshot, its T1 table and its series."""
    import vertexflow as vf
    from vertexflow.runs.runner import run_simulation

    run_simulation(vf.make_config(**CASES[name]), out, checkpoint_every=1e9)
    run = vf.open_run(out)
    t = run.state(-1)
    h = hashlib.sha256()
    h.update(np.float64(run.snapshot_times[-1]).tobytes())
    h.update(np.ascontiguousarray(t.vertices).tobytes())
    h.update(np.ascontiguousarray(t.traction).tobytes())
    ev = run.events
    for col in sorted(ev.columns):
        h.update(col.encode())
        values = ev[col].to_numpy()
        # An object column holds pointers: hash its text.
        h.update(values.astype(str).tobytes() if values.dtype == object else
                 np.ascontiguousarray(values).tobytes())
    for var in sorted(run.series.data_vars):
        h.update(str(var).encode())
        h.update(np.ascontiguousarray(run.series[var].values).tobytes())
    return h.hexdigest()


def _recorded() -> dict:
    return json.loads(HASHES.read_text()) if HASHES.exists() else {}


@pytest.mark.parametrize("name", sorted(CASES))
def test_trajectory_is_bit_for_bit_the_recorded_one(name, tmp_path):
    if name == "authors-tissue" and not AUTHORS.exists():
        pytest.skip("the authors' test tissue is absent")
    known = _recorded().get(cpu_key())
    if known is None or name not in known:
        pytest.skip(f"no recorded hashes for this CPU ({cpu_key()}): "
                    "python tests/test_trajectories.py --record")
    assert trajectory_hash(name, tmp_path / name) == known[name]


def _record() -> None:
    import tempfile

    data = _recorded()
    with tempfile.TemporaryDirectory() as d:
        data[cpu_key()] = {n: trajectory_hash(n, Path(d) / n) for n in sorted(CASES)}
    HASHES.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    print(json.dumps(data[cpu_key()], indent=1))


if __name__ == "__main__":
    if sys.argv[1:] == ["--record"]:
        _record()
    else:
        sys.exit("usage: python tests/test_trajectories.py --record")
