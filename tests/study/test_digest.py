"""Study digests: the report and compare from digests are those of the runs; bad digests are refused."""

import json
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from vertexflow.study import reproduce as st
from vertexflow.study import sweep as sw
from vertexflow.cli import app
from vertexflow.study.digest import (DIGESTS_DIR, FORMAT_VERSION, SUFFIX, DigestError, arrays_sha256, pack_f64,
                               read_digest, unpack_f64)


def test_packing_a_series_is_lossless():
    rng = np.random.default_rng(1)
    a = np.cumsum(rng.normal(0, 1e-5, 50_000)) + 0.15
    b = np.concatenate([a, [0.0, -0.0, -3.5, 1e300, 5e-324, np.inf, -np.inf]])
    for x in (a, b, np.zeros(0)):
        y = unpack_f64(pack_f64(x))
        assert y.dtype == np.float64 and np.array_equal(x.view(np.int64), y.view(np.int64))
    # what makes it worth it: a loading curve (steady loading, drops) packs to well under its
    # raw size, where zlib alone gains little
    import zlib

    t = np.arange(100_000)
    F = 0.15 + 1e-5 * (t % 997) / 997 + 1e-7 * np.sin(t / 50.0)
    raw = len(zlib.compress(F.tobytes(), 6))
    assert len(zlib.compress(pack_f64(F).tobytes(), 6)) < 0.7 * raw


#: A tiny study with adaptive steps and fixed-step twins of two of its runs (the pairs), and a
#: size with two speeds for the flow curve: seconds per run.
TINY = {"name": "tiny-digests", "name_keys": ["n_cells", "v", "seed", "dt_mode"],
        "base": {"relax": 5.0, "dt": 0.02, "record_every": 0.5, "conventions": "model", "steady_window": 1.0},
        "runs": [{"n_cells": n, "v": v, "until": u, "seed": s, "dt_mode": "adaptive", "snapshot_every": 0.5 / v}
                 for n in (30, 40) for v, u in ((0.05, 3.0), (0.02, 2.0)) for s in (1, 2)]
        + [{"n_cells": 40, "v": 0.02, "until": 2.0, "seed": s, "dt_mode": "fixed", "snapshot_every": 0.5 / 0.02}
           for s in (1, 2)]}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, client):
    """The tiny study run and reported, and a copy of it that holds only its digests."""
    root = tmp_path_factory.mktemp("digests")
    out = root / "study"
    assert sw.run_sweep(sw.Sweep.from_dict(TINY, source="test"), out, client=client).ok
    summary = st.build_report(out, n_boot=20)
    only = root / "digests-only"
    only.mkdir()
    shutil.copy(out / sw.INDEX_FILE, only / sw.INDEX_FILE)
    shutil.copytree(out / DIGESTS_DIR, only / DIGESTS_DIR)
    for cache in (out / st.REPORT_DIR).rglob(st.COLLAPSE_CACHE):
        dst = only / cache.relative_to(out)
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(cache, dst)
    for f in ("movie.gif", "movie.source"):
        if (out / st.REPORT_DIR / f).is_file():
            shutil.copy(out / st.REPORT_DIR / f, only / st.REPORT_DIR / f)
    return out, only, summary


def test_every_finished_run_wrote_its_digest(tiny):
    out, _, _ = tiny
    names = [r.name for r in sw.Sweep.from_dict(TINY, source="test").runs]
    have = sorted(p.name[: -len(SUFFIX)] for p in (out / DIGESTS_DIR).glob(f"*{SUFFIX}"))
    assert have == sorted(names)
    d = read_digest(out / DIGESTS_DIR / f"{names[0]}{SUFFIX}")
    assert d.header["format_version"] == FORMAT_VERSION and d.header["config"]["n_cells"] == 30
    assert d.header["steady"]["vt_start"] > 0 and len(d.header["outputs_sha256"]) == 64
    # plain arrays only: readable without pickle
    with np.load(out / DIGESTS_DIR / f"{names[0]}{SUFFIX}", allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)


def test_the_report_from_digests_is_the_report_from_the_runs(tiny, tmp_path):
    out, only, summary = tiny
    st.build_report(only, n_boot=20, to=tmp_path / "rep")
    again = json.loads((tmp_path / "rep" / st.REPORT_DIR / "summary.json").read_text())
    first = json.loads((out / st.REPORT_DIR / "summary.json").read_text())
    assert again["groups"] == first["groups"]
    for key in ("runs", "core_hours", "missing", "stopped", "movie"):
        assert again[key] == first[key], key
    label = next(iter(first["groups"]))
    a, b = out / st.REPORT_DIR / st._slug(label), tmp_path / "rep" / st.REPORT_DIR / st._slug(label)
    tables = sorted(p.name for p in a.glob("*.csv"))
    assert tables == sorted(p.name for p in b.glob("*.csv")) and "time_stepping.csv" in tables
    for name in tables:
        pd.testing.assert_frame_equal(pd.read_csv(a / name), pd.read_csv(b / name), check_exact=True, obj=name)
    assert sorted(p.name for p in a.glob("*.png")) == sorted(p.name for p in b.glob("*.png"))
    strip = lambda md: [ln for ln in md.splitlines() if "report_seconds" not in ln]  # noqa: E731
    assert strip((out / "report.md").read_text()) == strip((tmp_path / "rep" / "report.md").read_text())
    # compare: the same from the runs' report and from the digests' report
    c1 = st.compare_studies(out, out)
    c2 = st.compare_studies(tmp_path / "rep", tmp_path / "rep")
    assert c1.replace(out.name, "X") == c2.replace("rep", "X")


def test_the_time_stepping_section_has_every_row(tiny):
    from vertexflow.analysis.stepping import GROUP_FITS, STUDY_QUANTITIES

    out, _, summary = tiny
    label = next(iter(summary["groups"]))
    t = pd.read_csv(out / st.REPORT_DIR / st._slug(label) / "time_stepping.csv")
    at = t[t["where"] == "N = 40, v = 0.02"]
    # the runs count their flip-backs, so the rate compared is that of the T1s that rearrange
    assert list(at.quantity) == ["<F>", "T1 rate without flip-backs (per time unit)", *GROUP_FITS]
    assert (at.pairs == 2).all()
    # the steady <F> of the adaptive runs and of their twins: measured, with an error, next to the study's
    f = at[at.quantity == "<F>"].iloc[0]
    assert np.isfinite([f.adaptive, f.fixed, f.difference, f.difference_err, f.study_err]).all()
    assert f.difference_err > 0 and abs(f.difference) < 5 * f.difference_err
    study_rows = t[t["where"].str.startswith("study")]
    assert list(study_rows.quantity) == [*STUDY_QUANTITIES, "F_c(N=30)", "F_c(N=40)"]
    assert (study_rows["where"] == "study, 2 of 8 runs substituted").all()
    allowed = {"beyond the study", "resolved, within the study's error", "not resolved", "within the study's error",
               "not measured", "not measured by the study"}
    assert set(t.verdict) <= allowed
    # a quantity the study does not measure says so rather than giving a number
    none = study_rows[~np.isfinite(study_rows.adaptive)]
    assert (none.verdict == "not measured by the study").all()
    md = (out / "report.md").read_text()
    assert "### Time stepping" in md and "2 fixed-step twins of adaptive runs" in md


def _bad_copies(only: Path, tmp_path: Path) -> dict[str, Path]:
    """Copies of the digest study, each with one bad digest."""
    first = sorted((only / DIGESTS_DIR).glob(f"*{SUFFIX}"))[0]
    out = {}

    def copy(kind):
        d = tmp_path / kind
        shutil.copytree(only, d)
        return d, d / DIGESTS_DIR / first.name

    d, p = copy("truncated")
    p.write_bytes(first.read_bytes()[: first.stat().st_size // 2])
    out["truncated"] = d
    d, p = copy("altered")
    with np.load(first, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["coarse_F"] = arrays["coarse_F"].copy()
    arrays["coarse_F"][3] += 1e-3  # one number changed, the recorded hash kept
    np.savez_compressed(p, **arrays)
    out["altered"] = d
    d, p = copy("future")
    header = json.loads(arrays["header"].tobytes().decode())
    arrays["coarse_F"][3] -= 1e-3
    header["format_version"] = FORMAT_VERSION + 1
    arrays["header"] = np.frombuffer(json.dumps(header).encode(), np.uint8)
    np.savez_compressed(p, **arrays)
    out["future"] = d
    d, p = copy("not-a-digest")
    p.write_bytes(b"these are not the numbers you are looking for\n" * 10)
    out["not-a-digest"] = d
    d, p = copy("zip-without-header")
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("x.npy", b"")
    out["zip-without-header"] = d
    return out


@pytest.mark.parametrize("kind, words", [("truncated", "not a readable digest"), ("altered", "altered or damaged"),
                                         ("future", "newer than this vertexflow reads"),
                                         ("not-a-digest", "not a readable digest"),
                                         ("zip-without-header", "not a vertexflow digest")])
def test_a_bad_digest_is_refused_in_one_line_and_nothing_is_written(tiny, tmp_path, kind, words):
    _, only, _ = tiny
    study = _bad_copies(only, tmp_path)[kind]
    dest = tmp_path / f"rep-{kind}"
    res = CliRunner().invoke(app, ["report", str(study), "--out", str(dest)])
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and words in lines[0], res.output
    assert not dest.exists()
    with pytest.raises(DigestError):
        read_digest(sorted((study / DIGESTS_DIR).glob(f"*{SUFFIX}"))[0])


def test_the_hash_covers_every_array():
    a = {"x": np.arange(3.0), "y": np.zeros(2, np.uint16)}
    h = arrays_sha256(a)
    assert arrays_sha256({"x": np.arange(3.0), "y": np.zeros(2, np.uint16)}) == h
    assert arrays_sha256({"x": np.arange(3.0), "y": np.zeros(2, np.uint32)}) != h
    assert arrays_sha256({"x": np.arange(3.0) + 1e-16 * 3, "y": np.zeros(2, np.uint16)}) != h


def test_a_sweep_on_one_worker_writes_its_digests(tmp_path):
    """Reading the run inside the worker's task must not wait for a worker thread: with one
    worker, a read through the distributed client hung the sweep after its first run."""
    spec = {"name": "one-worker", "base": {"relax": 2.0, "dt": 0.02, "record_every": 0.5},
            "runs": [{"n_cells": 30, "v": 0.05, "until": 1.0, "seed": s} for s in (1, 2)]}
    s = sw.Sweep.from_dict(spec, source="test")
    res = sw.run_sweep(s, tmp_path / "study", workers=1)
    assert res.ok and len(res.finished) == 2
    assert sorted(p.name for p in (tmp_path / "study" / DIGESTS_DIR).iterdir()) == sorted(
        f"{r.name}{SUFFIX}" for r in s.runs)
