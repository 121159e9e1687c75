import numpy as np
import pytest
from typer.testing import CliRunner

import vertexflow as vf
from vertexflow.cli import app

runner = CliRunner()
SMALL = ["--cells", "40", "--seed", "3", "--v", "0.01", "--until", "0.05", "--relax", "2", "--dt", "0.02", "-q"]


def test_run_then_open_run_round_trip(tmp_path):
    out = tmp_path / "x"
    res = runner.invoke(app, ["run", "--out", str(out), "--snapshot-every", "2.5", *SMALL])
    assert res.exit_code == 0, res.output
    run = vf.open_run(out)
    assert run.config["n_cells"] == 40 and run.config["seed"] == 3 and run.config["dt"] == 0.02
    assert run.provenance["vertexflow"] == vf.__version__
    assert run.status["status"]["finished"] is True
    s = run.series
    assert s["F"].dtype == np.float64 and {"F", "vt", "W", "n_t1", "mean_speed"} <= set(s.data_vars)
    assert s["time"].values[0] == 0.0 and s["vt"].values[-1] == pytest.approx(0.05)
    assert run.relax["time"].values[0] == pytest.approx(-2.0) and run.relax["time"].values[-1] == 0.0
    assert run.n_snapshots == 3  # start, t = 2.5, end
    first, last = run.state(0), run.state(-1)
    vf.validate(first)
    vf.validate(last)
    assert last.vertices.shape == (76, 3) and len(last.cells) == 40
    np.testing.assert_allclose(last.traction.mean(), s["F"].values[-1])
    assert list(run.events.columns) == ["time", "step", "bond", "cell_P", "cell_Q", "cell_A", "cell_B", "phase"]


def test_same_config_and_seed_reproduce_the_run(tmp_path):
    for name in ("a", "b"):
        assert runner.invoke(app, ["run", "--out", str(tmp_path / name), *SMALL]).exit_code == 0
    a, b = vf.open_run(tmp_path / "a"), vf.open_run(tmp_path / "b")
    np.testing.assert_array_equal(a.series["F"].values, b.series["F"].values)
    np.testing.assert_array_equal(a.state(-1).vertices, b.state(-1).vertices)


@pytest.mark.parametrize("args,words", [
    (["--cells", "-4"], "n_cells"), (["--kappa", "0"], "kappa"), (["--dt", "1.0"], "dt"),
    (["--l-t1", "-1"], "l_T1"), (["--driver", "static"], "driver"),
    (["--driver", "quasistatic", "--delta", "0.02", "--rest-tol", "0.01"], "rest_tol"),
    (["--driver", "quasistatic", "--delta", "5", "--until", "2"], "delta"),
    (["--dt-mode", "sometimes"], "dt_mode"), (["--dt-cap", "0.05"], "dt_mode = 'adaptive'"),
    (["--dt-mode", "adaptive", "--dt-cap", "1.0"], "dt_cap"),
])
def test_bad_input_exits_2_and_writes_nothing(tmp_path, args, words):
    out = tmp_path / "bad"
    res = runner.invoke(app, ["run", "--out", str(out), *args])
    assert res.exit_code == 2
    assert words in res.output
    assert not out.exists()


def test_unknown_key_in_config_file(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("n_cells = 40\nspeed = 3\n")
    res = runner.invoke(app, ["run", "--out", str(tmp_path / "r"), "--config", str(cfg)])
    assert res.exit_code == 2 and "unknown parameter 'speed'" in res.output
    assert not (tmp_path / "r").exists()


def test_flags_override_the_config_file(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("n_cells = 30\nkappa = 0.05\n")
    out = tmp_path / "r"
    res = runner.invoke(app, ["run", "--out", str(out), "--config", str(cfg), *SMALL])
    assert res.exit_code == 0, res.output
    assert vf.open_run(out).config["n_cells"] == 40 and vf.open_run(out).config["kappa"] == 0.05


def test_existing_run_is_not_overwritten(tmp_path):
    out = tmp_path / "x"
    assert runner.invoke(app, ["run", "--out", str(out), *SMALL]).exit_code == 0
    before = (out / "config.toml").read_text()
    res = runner.invoke(app, ["run", "--out", str(out), *SMALL])
    assert res.exit_code == 2 and "--force" in res.output
    assert (out / "config.toml").read_text() == before
    assert runner.invoke(app, ["run", "--out", str(out), "--force", *SMALL]).exit_code == 0


def test_a_flat_periodic_run(tmp_path):
    out = tmp_path / "flat"
    res = runner.invoke(app, ["run", "--out", str(out), "--geometry", "periodic",
                              *[a if a != "40" else "36" for a in SMALL]])
    assert res.exit_code == 0, res.output
    run = vf.open_run(out)
    assert run.config["geometry"] == "periodic"
    last = run.state(-1)
    assert isinstance(last.geometry, vf.PeriodicBox) and last.vertices.shape == (72, 3)
    vf.validate(last)
    res = runner.invoke(app, ["run", "--out", str(tmp_path / "bad"), "--geometry", "periodic", "--cells", "9"])
    assert res.exit_code == 2 and "16" in res.output


def test_demo_never_overwrites_an_earlier_demo(tmp_path, monkeypatch):
    import vertexflow.cli as cli_mod

    calls = []

    def fake_run(cfg, out, force=False, progress=None):
        out.mkdir(parents=True)
        (out / "config.toml").write_text("x")
        calls.append((out, force))

    monkeypatch.setattr("vertexflow.runs.runner.run_simulation", fake_run)
    monkeypatch.setattr("vertexflow.viz.demo_figure", lambda run, png: None)
    monkeypatch.setattr("vertexflow.runs.io.open_run", lambda out: None)
    monkeypatch.setattr(cli_mod, "_report_stop", lambda out: None)
    monkeypatch.chdir(tmp_path)
    for _ in range(3):
        assert runner.invoke(app, ["demo", "-q"]).exit_code == 0
    assert [str(o) for o, _ in calls] == ["demo-run", "demo-run-2", "demo-run-3"]
    monkeypatch.undo()  # the real runner refuses an existing --out before doing any work
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, ["demo", "-q", "--out", "demo-run"])
    assert res.exit_code == 2 and "--force" in res.output


@pytest.mark.parametrize("args, code, words", [
    (["analyze", "/nonexistent", "--out", "r"], 2, "not a run directory"),
    (["analyze", ".", "--out", "r", "--formats", "jpg"], 2, "--formats"),
    (["sweep", "/nonexistent.toml", "--out", "s"], 2, "does not exist"),
    (["show", "/nonexistent"], 2, "not a run directory"),
    (["resume", "/nonexistent"], 2, "nothing to resume"),
    (["bench", "--sizes", "2"], 2, "--sizes"),
    (["bench", "--protocol", "--protocol-until", "0"], 2, "--protocol-until"),
    (["bench", "--sizes", "", "--renumber", "50"], 2, "--renumber"),
    (["bench", "--sizes", "", "--renumber", "1x"], 2, "--renumber"),
    (["bench", "--sizes", "100", "--steps", "0"], 2, "--steps"),
    (["bench", "--sizes", "100", "--repeats", "0"], 2, "--repeats"),
])
def test_study_commands_answer_bad_input_in_one_line(tmp_path, monkeypatch, args, code, words):
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, args)
    assert res.exit_code == code, res.output
    assert words in res.output and "Traceback" not in res.output
    assert len(res.output.strip().splitlines()) <= 3


@pytest.fixture
def calibrated(monkeypatch):
    """The cost estimate without timing a run: 100 ns per cell and step."""
    from vertexflow.study import sweep

    monkeypatch.setitem(sweep._CALIBRATION, "s_per_cell_step", 1e-7)


def test_reproduce_dry_run_prints_the_plan_and_writes_nothing(tmp_path, calibrated):
    out = tmp_path / "study"
    res = runner.invoke(app, ["reproduce", "--preset", "quick", "--out", str(out), "--dry-run"])
    assert res.exit_code == 0, res.output
    assert "runs to do" in res.output and "core-hours" in res.output
    from vertexflow.study.reproduce import preset_sweep

    spec = preset_sweep("quick", "model")
    assert all(r.name in res.output for r in spec.runs)
    assert not out.exists()


def test_reproduce_on_the_flat_box_says_so_and_refuses_another_space_in_one_line(tmp_path, calibrated):
    out = tmp_path / "study"
    res = runner.invoke(app, ["reproduce", "--preset", "quick", "--geometry", "periodic", "--out", str(out)],
                        input="n\n")
    assert res.exit_code == 0, res.output
    assert "preset quick under the model conventions on the periodic box:" in res.output
    assert not out.exists()
    res = runner.invoke(app, ["reproduce", "--preset", "quick", "--geometry", "sheared", "--out", str(out), "--dry-run"],
                        terminal_width=200)
    assert res.exit_code == 0, res.output
    assert "N100-rate0.045-seed1" in res.output and "N200-seed1-quasistatic" in res.output and not out.exists()
    assert "│    0.0036 │" in res.output  # a shear rate, where a traction run has its v
    res = runner.invoke(app, ["reproduce", "--preset", "quick", "--geometry", "cube", "--out", str(out), "--dry-run"])
    assert res.exit_code == 2 and "geometry: a preset runs on one of sphere, periodic, sheared (got 'cube')" in res.output
    assert len(res.output.strip().splitlines()) == 1


@pytest.mark.parametrize("answer", ["n\n", "\n"])
def test_reproduce_answered_no_starts_nothing(tmp_path, calibrated, answer):
    out = tmp_path / "study"
    res = runner.invoke(app, ["reproduce", "--preset", "quick", "--out", str(out)], input=answer)
    assert res.exit_code == 0, res.output
    assert "[y/N]" in res.output  # no is the default
    assert res.output.strip().splitlines()[-1].endswith("nothing started")
    assert not out.exists()


def test_a_run_below_the_safe_size_is_warned_about_in_one_line_and_runs(tmp_path):
    out = tmp_path / "small"
    res = runner.invoke(app, ["run", "--out", str(out), *SMALL])  # 40 cells
    assert res.exit_code == 0, res.output
    warning = [line for line in res.output.splitlines() if line.startswith("warning:")]
    assert len(warning) == 1 and "--cells 40" in warning[0] and "100 to 1000000" in warning[0]
    assert vf.open_run(out).status["status"]["finished"] is True
    cfg = tmp_path / "c.toml"
    cfg.write_text("n_cells = 30\n")
    res = runner.invoke(app, ["run", "--out", str(tmp_path / "c"), "--config", str(cfg), *SMALL[2:]])
    assert res.exit_code == 0 and "warning: n_cells 30 is below" in res.output


def test_a_run_of_the_safe_size_is_not_warned_about(tmp_path, monkeypatch):
    monkeypatch.setattr("vertexflow.runs.runner.run_simulation", lambda cfg, out, **kw: out.mkdir())
    monkeypatch.setattr("vertexflow.cli._report_stop", lambda out: None)
    res = runner.invoke(app, ["run", "--out", str(tmp_path / "x"), "--cells", "100", "-q"])
    assert res.exit_code == 0, res.output
    assert "warning" not in res.output


@pytest.mark.parametrize("content", ["", "<VTKFile>", "garbage"])
def test_an_unreadable_initial_file_is_refused_with_a_reason(tmp_path, content):
    bad = tmp_path / "bad.vtu"
    bad.write_text(content)
    out = tmp_path / "r"
    res = runner.invoke(app, ["run", "--out", str(out), "--initial", str(bad), "-q"])
    assert res.exit_code == 2, res.output
    line = " ".join(res.output.split())
    assert "not a readable vtu file: " in line and not line.rstrip().endswith(":")
    assert "Error" in line.split("not a readable vtu file: ")[1]  # at least the kind of failure
    assert not out.exists()


def test_markup_in_a_sweep_file_appears_verbatim_in_its_error(tmp_path):
    from typer.testing import CliRunner

    from vertexflow.cli import app

    sweep = tmp_path / "s.toml"
    sweep.write_text('[base]\nn_cells = 100\n[product]\nkapa = [0.1, 0.2]\n')
    res = CliRunner().invoke(app, ["sweep", str(sweep), "--out", str(tmp_path / "o"), "--dry-run"])
    assert res.exit_code == 2, res.output
    assert "[product] has unknown parameter(s) kapa" in " ".join(res.output.split()), res.output
    assert "Traceback" not in res.output


@pytest.mark.parametrize("where", ["file", "file-deeper"])
def test_an_out_through_a_file_is_one_line_and_exit_2(tmp_path, where):
    from typer.testing import CliRunner

    from vertexflow.cli import app

    f = tmp_path / "afile"
    f.write_text("x")
    out = f / "x" if where == "file" else f / "x" / "y"
    res = CliRunner().invoke(app, ["run", "--cells", "100", "--out", str(out), "-q"])
    assert res.exit_code == 2, res.output
    assert "is a file, not a folder" in " ".join(res.output.split()) and "Traceback" not in res.output
    assert f.read_text() == "x"
