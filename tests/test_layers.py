"""The package's layers stay one-way (import-linter contracts in pyproject.toml), and nothing
hides an upward import inside a function."""

import ast
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "metrology"
# The CLI defers its heavy commands' packages (torch, Open3D, WeasyPrint) to the command itself.
DEFERRING = {"cli.py"}


def test_the_import_linter_contracts_hold():
    exe = Path(sys.executable).with_name("lint-imports")
    proc = subprocess.run([str(exe)], capture_output=True, text=True, cwd=PACKAGE.parent)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert "0 broken" in proc.stdout


def test_no_function_level_imports_of_the_project_outside_the_cli():
    found = []
    for path in PACKAGE.rglob("*.py"):
        if path.relative_to(PACKAGE).as_posix() in DEFERRING:
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for fn in ast.walk(tree):
            if not isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            for node in ast.walk(fn):
                if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("metrology"):
                    found.append(f"{path.relative_to(PACKAGE)}:{node.lineno} {node.module}")
    assert not found, found


def test_validate_and_schema_stay_light():
    """`metrology validate` and `schema` load no torch, Open3D, trimesh or report libraries."""
    code = (
        "import sys, metrology.cli; "
        "print(sorted(m for m in ('torch', 'open3d', 'trimesh', 'matplotlib', 'weasyprint') "
        "if m in sys.modules))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert proc.stdout.strip() == "[]"
