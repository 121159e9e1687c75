"""Digests from elsewhere are checked before they are read: the archive's declared sizes and every
member's array header are bounded before anything is decompressed (``digest.check_members``)."""

import io
import json
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest

from vertexflow.study.digest import DigestError, digest_limit, read_digest

SHIPPED = sorted((Path(__file__).resolve().parents[2] / "studies" / "quick-model" / "digests").glob("*.digest.npz"))


def header_bytes(**fields) -> np.ndarray:
    head = {"format": "vertexflow-digest", "format_version": 1, **fields}
    return np.frombuffer(json.dumps(head).encode(), dtype=np.uint8)


def test_a_shipped_digest_reads():
    assert SHIPPED, "the quick-model study ships its digests"
    d = read_digest(SHIPPED[0])
    assert "F" in d.arrays


def test_a_digest_that_expands_past_the_limit_is_refused_before_decompressing(tmp_path, monkeypatch):
    p = tmp_path / "bomb.digest.npz"
    np.savez_compressed(p, header=header_bytes(), F=np.zeros(40_000_000, dtype=np.uint8))  # 40 MB of zeros
    assert p.stat().st_size < 200_000
    monkeypatch.setenv("VERTEXFLOW_DIGEST_LIMIT", str(10 * 1024 ** 2))
    assert digest_limit() == 10 * 1024 ** 2
    tracemalloc.start()
    with pytest.raises(DigestError, match="beyond the limit") as e:
        read_digest(p)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 5 * 1024 ** 2, peak
    assert str(p) in str(e.value) and "\n" not in str(e.value)


def test_a_member_that_declares_a_huge_array_is_refused(tmp_path):
    p = tmp_path / "huge.digest.npz"
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False, "shape": (10 ** 13,)})
    with zipfile.ZipFile(p, "w") as zf:
        zf.writestr("header.npy", _npy(header_bytes()))
        zf.writestr("F.npy", buf.getvalue() + b"\0" * 64)
    tracemalloc.start()
    with pytest.raises(DigestError, match="declares a 10000000000000 array"):
        read_digest(p)
    assert tracemalloc.get_traced_memory()[1] < 5 * 1024 ** 2
    tracemalloc.stop()


def _npy(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    return buf.getvalue()


def test_an_object_member_is_refused_without_advice_to_unpickle(tmp_path):
    p = tmp_path / "obj.digest.npz"
    buf = io.BytesIO()
    np.save(buf, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with zipfile.ZipFile(p, "w") as zf:
        zf.writestr("header.npy", _npy(header_bytes()))
        zf.writestr("F.npy", buf.getvalue())
    with pytest.raises(DigestError) as e:
        read_digest(p)
    msg = str(e.value)
    assert "object" in msg and "allow_pickle" not in msg and "pickle" not in msg.replace("unpickl", "")


@pytest.mark.parametrize("version,words", [("1", "not a whole number"), (0, "not a whole number"),
                                           (True, "not a whole number"), (99, "newer than this vertexflow")])
def test_a_bad_format_version_says_what_is_wrong(tmp_path, version, words):
    p = tmp_path / "v.digest.npz"
    np.savez(p, header=header_bytes(format_version=version), F=np.zeros(3))
    with pytest.raises(DigestError, match=words):
        read_digest(p)


def test_a_bad_limit_is_named(monkeypatch):
    monkeypatch.setenv("VERTEXFLOW_DIGEST_LIMIT", "lots")
    with pytest.raises(DigestError, match="VERTEXFLOW_DIGEST_LIMIT"):
        digest_limit()
