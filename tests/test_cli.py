"""The command line: what each command prints and the exit codes."""

import json

import pytest

from metrology.cli import main
from metrology.config import Job


def test_validate_ok(project, capsys):
    assert main(["validate", str(project / "jobs" / "demo.toml")]) == 0
    assert capsys.readouterr().out == "ok\n"


def test_validate_broken_prints_lines_and_exits_1(project, capsys):
    path = project / "jobs" / "demo.toml"
    path.write_text(path.read_text().replace("tol_plus_mm = 0.2", "tol_plus_mm = -0.01"))
    assert main(["validate", str(path)]) == 1
    err = capsys.readouterr().err
    assert err == f"{path}: features[0].tol_plus_mm: must be > 0 (got -0.01)\n"
    assert "Traceback" not in err


def test_schema_is_the_job_schema(capsys):
    assert main(["schema"]) == 0
    assert json.loads(capsys.readouterr().out) == Job.model_json_schema()


def test_usage_errors_exit_2(capsys):
    assert main(["validate"]) == 2
    assert main(["no-such-command"]) == 2


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.startswith("metrology ")


def test_run_writes_the_run_directory_and_the_database_row(project, capsys):
    from tests.jobs import short_job

    short_job(project)
    out, db = project / "run", project / "results.sqlite"
    assert (
        main(
            [
                "run",
                str(project / "jobs" / "demo.toml"),
                "--out",
                str(out),
                "--db",
                str(db),
                "--no-progress",
            ]
        )
        == 0
    )
    captured = capsys.readouterr()
    printed = captured.out
    assert (
        "reconstruction: CD" in printed
        and "part verdict:" in printed
        and "bore diameter" in printed
    )
    assert f"surface mesh: {out / 'surface_mesh.ply'}" in printed
    assert "warning: no probe qualification record for 'ruby-r10'" in captured.err
    assert {
        "job.toml",
        "probe.toml",
        "run.log",
        "results.json",
        "surface.ply",
        "trace.parquet",
        "recording.rrd",
        "checkpoint.npz",
        "report.html",
        "report.pdf",
    } <= {p.name for p in out.iterdir()}
    results = json.loads((out / "results.json").read_text())
    assert results["status"] == "complete" and results["missing"] == []
    assert db.is_file()


def test_resume_needs_a_checkpoint(project, capsys):
    assert (
        main(["run", str(project / "jobs" / "demo.toml"), "--resume", str(project), "--quiet"]) == 1
    )
    assert "no checkpoint.npz" in capsys.readouterr().err


def test_unexpected_errors_exit_3_with_the_traceback_in_a_log(monkeypatch, capsys):
    import metrology.cli

    def boom(path):
        raise RuntimeError("kaboom")

    monkeypatch.setattr(metrology.cli, "load_job", boom)
    assert main(["validate", "x.toml"]) == 3
    err = capsys.readouterr().err
    assert "RuntimeError: kaboom" in err and "Traceback" not in err


def test_interrupt_exits_130(monkeypatch, capsys):
    import metrology.cli

    def interrupted(path):
        raise KeyboardInterrupt

    monkeypatch.setattr(metrology.cli, "load_job", interrupted)
    assert main(["validate", "x.toml"]) == 130


@pytest.mark.parametrize("suffix", ["stl", "ply"])
def test_parts_export(tmp_path, suffix, capsys):
    import trimesh

    out = tmp_path / f"bore.{suffix}"
    assert main(["parts", "export", "obj1", str(out)]) == 0
    assert trimesh.load(out).is_watertight


def test_parts_export_unknown(tmp_path, capsys):
    assert main(["parts", "export", "obj9", str(tmp_path / "x.stl")]) == 1
    assert "unknown part 'obj9'" in capsys.readouterr().err


def test_parts_list(capsys):
    assert main(["parts", "list"]) == 0
    out = capsys.readouterr().out
    assert "obj8" in out and "62.117" in out
    assert "17 built-in parts (8 of them the paper's benchmark" in out


def test_a_warning_outside_a_run_is_one_line(monkeypatch, capsys):
    import warnings

    import metrology.cli

    def warns(path):
        warnings.warn("something odd", RuntimeWarning, stacklevel=1)
        raise metrology.cli.JobError(f"{path}: file not found")

    monkeypatch.setattr(metrology.cli, "load_job", warns)
    assert main(["validate", "x.toml"]) == 1
    err = capsys.readouterr().err
    assert "warning: RuntimeWarning: something odd\n" in err and "warnings.warn" not in err


def test_a_path_with_a_newline_is_printed_escaped(tmp_path, capsys):
    """Issue 25, item 16: paths with a newline were printed raw (a forged second line)."""
    odd = tmp_path / "a\nerror: fake.toml"
    assert main(["validate", str(odd)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "a\\nerror: fake.toml" in err


def test_scripts_get_the_verdict_the_json_and_an_exit_code(project, tmp_path, capsys):
    """Issue 23, CLI: -q prints the verdict line only, --json results.json, --fail-exit-code
    exits 6 on a failed part and 7 on one not shown to conform; `report` on a folder of runs takes
    the latest; progress and stages go to stderr as plain lines off a terminal."""
    from tests.jobs import SHORT, write_job

    path = write_job(project, exploration=SHORT)
    runs, db = tmp_path / "runs", str(tmp_path / "db.sqlite")
    assert main(["run", str(path), "-o", str(runs / "a"), "--db", db, "-q"]) == 0
    captured = capsys.readouterr()
    verdict = json.loads((runs / "a" / "results.json").read_text())["verdict"]
    assert captured.out == f"part verdict: {verdict}\n"
    assert "exploring:" not in captured.err  # -q: no progress either
    code = main(["run", str(path), "-o", str(runs / "b"), "--db", db, "--json", "--fail-exit-code"])
    captured = capsys.readouterr()
    printed = json.loads(captured.out)
    assert printed == json.loads((runs / "b" / "results.json").read_text())
    assert code == {"pass": 0, "fail": 6}.get(printed["verdict"], 7)
    assert main(["run", str(path), "-o", str(runs / "c"), "--db", db, "--no-progress"]) == 0
    assert "exploring:" not in capsys.readouterr().err
    assert main(["report", str(runs), "--html-only"]) == 0
    assert f"latest run in {runs}: {runs / 'c'}" in capsys.readouterr().err


def test_progress_off_a_terminal_is_plain_lines_on_stderr_then_each_stage(capsys):
    from metrology.run.progress import ExplorationProgress, stage

    with ExplorationProgress(True, 20, 0) as bar:
        for i in range(1, 21):
            bar.update(i, 10 * i, "sliding", 1.5e-3, 2.0 * i)
    stage(True, "reconstructing the surface")
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert lines[0] == "exploring: 0 of 20 updates done" and len(lines) == 12
    assert "uncertainty at the probe 1.50e-03" in lines[-2] and " left" in lines[-2]
    assert lines[-1] == "reconstructing the surface …"


def test_every_commands_help_keeps_its_bracketed_job_tables(capsys, monkeypatch):
    """Help texts name job tables in brackets ([part], [[features]]); rich takes an unescaped
    bracket for markup and drops it, leaving "its  and probe"."""
    import click
    import typer

    from metrology.cli import app

    monkeypatch.setenv("COLUMNS", "300")
    root = typer.main.get_command(app)

    def commands(group, path):
        for name, command in getattr(group, "commands", {}).items():
            yield [*path, name]
            yield from commands(command, [*path, name])

    for path in commands(root, []):
        assert main([*path, "--help"]) == 0
        out = click.unstyle(capsys.readouterr().out)
        assert "[]" not in out and "its  and" not in out, (path, out)
