"""The runnable examples in the docstrings and in docs/analysis.md."""

import doctest
import importlib
import re
from pathlib import Path

import pytest

MODULES = ["powerlaw_fit", "avalanches", "durations"]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    mod = importlib.import_module(f"vertexflow.analysis.{name}")
    res = doctest.testmod(mod)
    assert res.attempted > 0 and res.failed == 0


def test_markdown_example_runs(tmp_path, monkeypatch):
    doc = Path(__file__).resolve().parents[2] / "docs" / "analysis.md"
    if not doc.exists():
        pytest.skip("docs/analysis.md not present")
    blocks = re.findall(r"```python\n(.*?)```", doc.read_text(), re.S)
    assert blocks
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(blocks[0], str(doc), "exec"), ns)
    assert "report" in ns
