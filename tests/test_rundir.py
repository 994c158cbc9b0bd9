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


def test_surface_ply_normals_point_out_of_the_material_as_scan_software_expects(tmp_path):
    """Issue 23: surface.ply's normals point outward (away from the material), as
    surface_mesh.ply's faces are wound; read back they point toward it again, the package's way,
    and a file from before (normals toward the material, said in its header) reads the same."""
    import numpy as np

    from metrology.outputs import read_points, write_points

    th = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    points = np.c_[30 * np.cos(th), 30 * np.sin(th), np.zeros(50)]  # a bore's wall
    toward = np.c_[np.cos(th), np.sin(th), np.zeros(50)]  # the material lies outside the bore
    path = write_points(tmp_path / "surface.ply", points, toward)
    data = path.read_bytes()
    assert b"normals outward, away from the material" in data
    end = data.index(b"end_header\n") + len(b"end_header\n")
    stored = np.frombuffer(data[end:], dtype="<f8").reshape(50, 6)
    np.testing.assert_allclose(stored[:, 3:], -toward)  # into the bore: the open side
    p, n = read_points(path)
    np.testing.assert_allclose(p, points) and np.testing.assert_allclose(n, toward)
    old = data[:end].replace(
        b"normals outward, away from the material", b"normals toward the material"
    )
    body = np.hstack([points, toward]).astype("<f8").tobytes()
    (tmp_path / "old.ply").write_bytes(old + body)
    np.testing.assert_allclose(read_points(tmp_path / "old.ply")[1], toward)
