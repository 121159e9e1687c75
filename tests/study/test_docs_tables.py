"""The docs' tables of results are what ``vertexflow report`` gives on the shipped digests."""

from pathlib import Path

import pytest

from vertexflow.study import reproduce as st

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_the_docs_tables_are_what_report_gives_on_the_shipped_digests():
    doc = ROOT / "docs" / "study.md"
    assert st.TABLE_OPEN in doc.read_text()
    stale = st.docs_tables(doc, ROOT)
    assert stale == [], (f"docs/study.md disagrees with the report of {stale}; write the tables again with "
                         "python -c \"from vertexflow import study; study.docs_tables('docs/study.md', '.', update=True)\"")


def test_a_table_block_names_a_shipped_study():
    text = (ROOT / "docs" / "study.md").read_text()
    i = text.index(st.TABLE_OPEN)
    rel = text[i + len(st.TABLE_OPEN):text.index("-->", i)].strip()
    assert (ROOT / rel / "study.toml").is_file() and any((ROOT / rel / "digests").iterdir())
