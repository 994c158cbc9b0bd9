"""outputs.rundir: the run directory layout."""

from metrology.outputs import RunDirectory


def test_run_directory_default_layout(tmp_path):
    a = RunDirectory.create("demo", root=tmp_path)
    b = RunDirectory.create("demo", root=tmp_path)
    assert a.path.parent == tmp_path / "demo" and a.path != b.path
    assert a.path.name.endswith("Z") or "Z-" in a.path.name
