"""``python -m vertexflow``: the command line."""

from .cli import app

app()
