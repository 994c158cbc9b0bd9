"""outputs.rundir: the run directory layout."""

from pathlib import Path

import pytest

from metrology.errors import MetrologyError
from metrology.outputs import RunDirectory


def test_run_directory_default_layout(tmp_path):
    a = RunDirectory.create("demo", root=tmp_path)
    b = RunDirectory.create("demo", root=tmp_path)
    assert a.path.parent == tmp_path / "demo" and a.path != b.path
    assert a.path.name.endswith("Z") or "Z-" in a.path.name


def test_runs_starting_together_never_share_a_folder(tmp_path, monkeypatch):
    """Issue 25, item 4: an exists() check before mkdir(exist_ok=True) let two processes share one
    folder. Here every run of the same second gets its own, made atomically."""
    import metrology.outputs.rundir as rundir

    monkeypatch.setattr(rundir, "utc_stamp", lambda: "20261216T090000Z")
    folders = {RunDirectory.create("demo", root=tmp_path).path for _ in range(5)}
    assert len(folders) == 5 and all(p.is_dir() for p in folders)
    real_mkdir = Path.mkdir

    def raced(self, *args, **kwargs):  # another process makes the folder between check and mkdir
        if self.name == "20261216T090000Z-5" and not kwargs.get("exist_ok"):
            real_mkdir(self)
        return real_mkdir(self, *args, **kwargs)

    monkeypatch.setattr(Path, "mkdir", raced)
    assert RunDirectory.create("demo", root=tmp_path).path.name == "20261216T090000Z-6"


def test_out_must_be_empty_or_new(tmp_path):
    """Issue 25, item 7: --out into a used folder mixed two runs' trace parts and results."""
    used = tmp_path / "used"
    (used / "trace").mkdir(parents=True)
    with pytest.raises(MetrologyError, match=r"used: --out is not empty.*--resume"):
        RunDirectory.create("demo", out=used)
    (tmp_path / "file").write_text("x")
    with pytest.raises(MetrologyError, match="--out is a file"):
        RunDirectory.create("demo", out=tmp_path / "file")
    with pytest.raises(MetrologyError, match="cannot create the run directory"):
        RunDirectory.create("demo", out=tmp_path / "file" / "run")
    empty = tmp_path / "empty"
    empty.mkdir()
    assert RunDirectory.create("demo", out=empty).path == empty
