"""Every command's --help reads cleanly: section names intact, one default per option in one style."""

import re

import pytest
import typer.main
from typer.testing import CliRunner

from vertexflow.cli import app

runner = CliRunner()
COMMANDS = sorted(typer.main.get_command(app).commands)


def _help(args):
    res = runner.invoke(app, [*args, "--help"], terminal_width=100)
    assert res.exit_code == 0, res.output
    return res.output


def _entries(text):
    """The options' and arguments' entries, each joined onto one line."""
    entries, section = [], False
    for line in text.splitlines():
        if line.strip() in ("Options:", "Arguments:"):
            section = True
            continue
        if not line.strip() or not line.startswith(" "):
            section = False
            continue
        if section:
            if re.match(r"^  \S", line):
                entries.append(line.strip())
            elif entries:
                entries[-1] += " " + line.strip()
    return entries


def test_every_command_is_covered():
    assert {"run", "resume", "demo", "bench", "sweep", "reproduce", "report", "compare", "show", "movie",
            "export", "analyze"} <= set(COMMANDS)


@pytest.mark.parametrize("args", [[]] + [[c] for c in COMMANDS], ids=lambda a: a[0] if a else "vertexflow")
def test_help_text_is_clean(args):
    text = _help(args)
    flat = " ".join(text.split())
    for leftover in (", ,", "[]", ": ,", "<bool>", "[ ]"):
        assert leftover not in flat, (leftover, text)
    for line in text.splitlines():
        assert not line.rstrip().endswith(" ."), line
    entries = _entries(text)
    assert entries or not args
    for e in entries:
        assert e.count("default") <= 1, e
        # The one style: "[default: X]"; never a bare "[X]" default or "(default: X)".
        assert "(default" not in e and "default " not in e.replace("[default: ", ""), e
        assert not re.search(r"\[(?!default: |required\])[^\]]*\]\.?$", e) or "[[" in e, e


def test_sweep_help_names_the_sections_of_a_sweep_file():
    text = " ".join(_help(["sweep"]).split())
    assert "[base], [product], [zip], [[runs]]" in text


def test_flags_show_no_type_and_options_their_default_once():
    text = " ".join(_help(["run"]).split())
    assert "--force Overwrite" in text
    assert "[default: 0.1]" in text and text.count("[default: 1]") == 1  # --threads, once
    assert "[default: 200]" in text
