"""`vertexflow analyze` on a run the engine really wrote (not a fake run object)."""

import json

from typer.testing import CliRunner

from vertexflow.cli import app

runner = CliRunner()


def test_analyze_reads_a_real_run(tmp_path):
    run_dir = tmp_path / "r"
    res = runner.invoke(app, ["run", "--out", str(run_dir), "--cells", "40", "--seed", "2", "--v", "0.01",
                              "--kappa", "0.05", "--until", "3", "--relax", "5", "--dt", "0.02",
                              "--l-t1", "0.04", "--record-every", "0.5", "-q"])
    assert res.exit_code == 0, res.output
    out = tmp_path / "report"
    res = runner.invoke(app, ["analyze", str(run_dir), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert (out / "loading.png").is_file() and (out / "exponents.json").is_file()
    data = json.loads((out / "exponents.json").read_text())
    assert data  # the table is written even when a measurement had to be skipped
