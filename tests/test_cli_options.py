"""The command line's options for the run configuration come from ``RunConfig`` alone: each
field's flag shows the field's description, its allowed range and its default, and ``cli.py``
restates none of them. The options of where a sweep's runs go are declared once for ``sweep``
and ``reproduce``."""

import ast
import re
import subprocess
import sys
import textwrap
import typing
from pathlib import Path

import pytest
from typer.testing import CliRunner

from vertexflow import cli
from vertexflow.cli import FLAGS, NOT_OPTIONS, RUN_FIELDS, app
from vertexflow.runs.config import RunConfig

runner = CliRunner()
CLI_SOURCE = Path(cli.__file__).read_text()
FIELDS = RunConfig.model_fields


def _entries(command):
    """Option flag -> its help entry on one line (a terminal wide enough for no wrapping)."""
    res = runner.invoke(app, [command, "--help"], terminal_width=2000)
    assert res.exit_code == 0, res.output
    entries = []
    for line in res.output.splitlines():
        if re.match(r"^  -", line):
            entries.append(line.strip())
        elif line.startswith("   ") and entries:  # a help put below a long option name
            entries[-1] += " " + line.strip()
    out = {}
    for e in entries:
        m = re.match(r"^(?:-\w, )?(--[\w-]+)(?: (<[^>]*>))?\s+(.*)$", e)
        out[m.group(1)] = (m.group(2), m.group(3))
    return out


RUN_HELP = _entries("run")


def _rendered(text, flags=FLAGS):
    return re.sub(r"``(\w+)``", lambda m: flags.get(m.group(1), m.group(1)), text)


def _number(text):
    return 2 ** int(text[2:]) if text.startswith("2^") else float(text)


def test_every_field_is_an_option_of_run_or_said_why_not():
    assert not set(RUN_FIELDS) & set(NOT_OPTIONS)
    assert set(RUN_FIELDS) | set(NOT_OPTIONS) == set(FIELDS)
    assert len(set(RUN_FIELDS)) == len(RUN_FIELDS)


@pytest.mark.parametrize("name", RUN_FIELDS)
def test_the_help_of_a_field_is_the_models(name):
    info = FIELDS[name]
    metavar, help_ = RUN_HELP[FLAGS[name]]
    assert help_.startswith(_rendered(info.description)), help_
    # the default: the model's value, or what the model says None stands for
    shown = re.search(r"\[default: (.*)\]\.$", help_).group(1)
    if info.default is None:
        assert shown == _rendered(info.json_schema_extra["unset"])
    elif isinstance(info.default, str):
        assert shown == info.default
    else:
        assert _number(shown) == info.default
    # the allowed range: exactly the field's constraints
    want = {}
    for m in info.metadata:
        for attr in ("ge", "gt", "le", "lt"):
            if getattr(m, attr, None) is not None:
                want[attr] = getattr(m, attr)
    bounds = re.search(rf"; (?:(\S+) (<=|<) )?{name}(?: (<=|<|>=|>) (\S+))? \[default", help_)
    if not want:
        assert bounds is None, help_
    else:
        low, lop, uop, up = bounds.groups()
        got = {}
        if low is not None:
            got["ge" if lop == "<=" else "gt"] = _number(low)
        if uop in ("<=", "<"):
            got["le" if uop == "<=" else "lt"] = _number(up)
        elif uop in (">=", ">"):
            got["ge" if uop == ">=" else "gt"] = _number(up)
        assert got == want, help_
    # the choices of a Literal field
    args = [a for a in typing.get_args(info.annotation) if a is not type(None)] or [info.annotation]
    if typing.get_origin(info.annotation) is typing.Literal:
        args = [info.annotation]
    if typing.get_origin(args[0]) is typing.Literal:
        assert metavar == "<" + "|".join(typing.get_args(args[0])) + ">"
    else:
        assert metavar in ("<int>", "<float>", "<path>")


def test_every_field_says_what_it_is_in_the_model():
    refs = set()
    for name, info in FIELDS.items():
        assert info.description and not info.description.endswith("."), name
        assert "default" not in info.description, name  # the default is shown apart, once
        if info.default is None:
            assert info.json_schema_extra["unset"], name
        texts = [info.description, (info.json_schema_extra or {}).get("unset", "")]
        refs |= {r for t in texts for r in re.findall(r"``(\w+)``", t)}
    assert refs <= set(FIELDS), refs - set(FIELDS)


def test_cli_restates_no_option_of_a_field():
    tree = ast.parse(CLI_SOURCE)
    declared = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "Option":
            declared |= {a.value for a in node.args if isinstance(a, ast.Constant) and isinstance(a.value, str)}
    assert not declared & set(FLAGS.values()), declared & set(FLAGS.values())
    strings = [n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)]
    for name, info in FIELDS.items():
        assert not any(info.description in s for s in strings), name
        if info.default is not None and not isinstance(info.default, bool):
            for text in {str(info.default), f"{info.default:g}" if not isinstance(info.default, str) else ""} - {""}:
                assert not any(f"[default: {text}]" in s for s in strings), (name, text)


def test_a_change_of_the_model_is_a_change_of_the_help():
    """The declaration of a field is the one source: change its description, default and range,
    and ``run --help`` follows, with nothing changed in the command line."""
    code = textwrap.dedent("""
        import annotated_types
        from typer.testing import CliRunner
        from vertexflow.runs.config import RunConfig

        info = RunConfig.model_fields["kappa"]
        info.description = "Stiffness of the traction springs, renamed (K A0)"
        info.default = 0.5
        info.metadata = [annotated_types.Gt(0.25), annotated_types.Lt(7.0)]
        from vertexflow.cli import app

        res = CliRunner().invoke(app, ["run", "--help"], terminal_width=2000)
        print(next(line for line in res.output.splitlines() if "--kappa" in line))
    """)
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split(None, 2)[2].strip() == ("Stiffness of the traction springs, renamed (K A0); "
                                                    "0.25 < kappa < 7 [default: 0.5].")


def test_every_flag_sets_its_field(tmp_path, monkeypatch):
    seen = {}
    monkeypatch.setattr("vertexflow.runs.runner.run_simulation", lambda cfg, out, **kw: seen.update(cfg=cfg))
    monkeypatch.setattr("vertexflow.cli._report_stop", lambda out: None)
    given = {"geometry": "sphere", "n_cells": 120, "Lambda": 0.2, "kappa": 0.02, "v": 0.002, "dt": 0.005,
             "dt_mode": "implicit", "dt_cap": 0.05, "implicit_tol": 2e-4, "l_T1": 0.004, "t1_ratio": 1.5, "seed": 7, "until": 1.5,
             "steady_window": 0.5, "steady_avalanches": 3, "relax": 10.0, "record_every": 0.5,
             "snapshot_every": 50.0, "conventions": "model", "polarity_transport": "project",
             "initial_points": "voronoi", "lloyd_steps": 2, "driver": "driven", "delta": 0.01, "rest_tol": 1e-5,
             "rest_max_time": 100.0, "shear_rate": 0.002, "kappa_gamma": 0.05, "mu_gamma": 20.0,
             "shear_drive": "rate", "delta_gamma": 0.002}
    assert set(given) == set(RUN_FIELDS) - {"initial_file", "initial_format"}  # a tissue file: test_cli.py
    args = [a for k, v in given.items() for a in (FLAGS[k], str(v))]
    res = runner.invoke(app, ["run", "--out", str(tmp_path / "x"), "-q", *args])
    assert res.exit_code == 0, res.output
    cfg = seen["cfg"]
    assert {k: getattr(cfg, k) for k in given} == given


def test_resume_names_the_flags_to_drop(tmp_path):
    res = runner.invoke(app, ["run", "--resume", str(tmp_path / "x"), "--points", "voronoi", "--l-t1", "0.01",
                              "--cells", "50", "--lambda", "0.2"])
    assert res.exit_code == 2
    assert "drop --cells, --lambda, --l-t1, --points" in " ".join(res.output.split())


def test_reproduce_takes_the_conventions_of_the_model():
    metavar, help_ = _entries("reproduce")["--conventions"]
    info = FIELDS["conventions"]
    assert metavar == "<model|authors>"
    assert help_ == _rendered(info.description, {}) + f" [default: {info.default}]."


WHERE_FLAGS = ["--workers", "--scheduler", "--cluster", "--jobs", "--cores-per-job", "--walltime", "--queue",
               "--tls", "--hours"]


def test_sweep_and_reproduce_share_one_set_of_cluster_options():
    sweep, reproduce = _entries("sweep"), _entries("reproduce")
    assert [f for f in sweep if f in WHERE_FLAGS] == WHERE_FLAGS
    assert {f: sweep[f] for f in WHERE_FLAGS} == {f: reproduce[f] for f in WHERE_FLAGS}
    for f in WHERE_FLAGS:  # written once
        assert CLI_SOURCE.count(f'"{f}"') == 1, f


def test_the_bench_sizes_default_is_the_benchmarks_own():
    import inspect

    from vertexflow import cli
    from vertexflow.study.benchmark import DEFAULT_SIZES

    default = inspect.signature(cli.bench).parameters["sizes"].default.default
    assert default == ",".join(map(str, DEFAULT_SIZES))
