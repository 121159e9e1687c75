"""MkDocs hooks: pages made from the project's own text at build time.

* ``<!-- cli: run -->`` becomes the help text of ``vertexflow run``, so that the command-line
  reference can never disagree with the commands.
* ``<!-- readme -->`` becomes the README (its links made relative to the site), so that the
  home page is the quick start users see in the repository.
"""

import re
from pathlib import Path

_ROOT = Path(__file__).resolve().parents[1]

_MARK = re.compile(r"^<!-- cli: ?([a-z-]*) -->$", re.M)


def _help(command: str) -> str:
    from typer.testing import CliRunner

    from vertexflow.cli import app

    args = [command, "--help"] if command else ["--help"]
    res = CliRunner().invoke(app, args, env={"COLUMNS": "100", "NO_COLOR": "1", "TERM": "dumb"}, color=False)
    text = re.sub(r"\x1b\[[0-9;]*m", "", res.output)
    return f"```text\n{text.rstrip()}\n```"


def _readme() -> str:
    text = (_ROOT / "README.md").read_text()
    text = text.replace("](docs/", "](")
    # Files outside the site are named, not linked.
    return re.sub(r"\[([^\]]+)\]\((benchmarks/[^)]+)\)", r"`\2`", text)


def on_page_markdown(markdown, page, config, files):
    markdown = markdown.replace("<!-- readme -->", _readme())
    return _MARK.sub(lambda m: _help(m.group(1)), markdown)
