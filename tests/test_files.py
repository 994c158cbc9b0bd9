"""files: atomic writes."""

import os

import pytest

from metrology.files import atomic_write_json, atomic_write_text, atomic_writer


def test_interrupted_write_leaves_the_previous_file_intact(tmp_path, monkeypatch):
    path = tmp_path / "results.json"
    atomic_write_text(path, "old")

    def crash(fd):
        raise KeyboardInterrupt  # the process dies after writing part of the new file

    monkeypatch.setattr(os, "fsync", crash)
    with pytest.raises(KeyboardInterrupt):
        atomic_write_text(path, "new " * 100_000)
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["results.json"]  # no temp file left


def test_atomic_json_refuses_nan(tmp_path):
    with pytest.raises(ValueError):
        atomic_write_json(tmp_path / "x.json", {"x": float("nan")})


def test_a_streamed_write_replaces_the_file_only_when_it_ends(tmp_path):
    """atomic_writer (trace.parquet and the checkpoint are streamed into it): until the block
    ends the old file is what a reader sees; an error inside it leaves the old file and no
    temporary behind."""
    path = tmp_path / "trace.parquet"
    path.write_bytes(b"old")
    with atomic_writer(path) as fh:
        fh.write(b"new")
        assert path.read_bytes() == b"old"
    assert path.read_bytes() == b"new"
    with pytest.raises(RuntimeError), atomic_writer(path) as fh:
        fh.write(b"half")
        raise RuntimeError("killed")
    assert path.read_bytes() == b"new" and os.listdir(tmp_path) == ["trace.parquet"]
