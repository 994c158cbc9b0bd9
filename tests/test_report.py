"""outputs.report: the HTML and PDF a run writes, as a browser and a PDF reader show them."""

import html.parser
import os
import shutil
import subprocess

import numpy as np
import pytest

from metrology.cli import main
from metrology.outputs import write_reports
from metrology.run import run_job

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--enable-logging=stderr",
    "--v=0",
]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A small real run (short exploration of OBJ.1 with the demo's two features)."""
    from tests.jobs import copy_project, short_job

    root = copy_project(tmp_path_factory.mktemp("report"))
    job = short_job(root, max_updates=6)
    outcome = run_job(job, out=root / "run", progress=False)
    return outcome.run_dir.path


class _Rows(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.in_features, self.rows, self.cells = False, [], None

    def handle_starttag(self, tag, attrs):
        if tag == "table" and ("id", "features") in attrs:
            self.in_features = True
        elif (
            self.in_features
            and tag == "tr"
            and any(k == "class" and v.startswith("row-") for k, v in attrs)
        ):
            self.cells = []
        elif tag == "td" and self.cells is not None:
            self.cells.append("")

    def handle_data(self, data):
        if self.cells:
            self.cells[-1] += data.strip()

    def handle_endtag(self, tag):
        if tag == "tr" and self.cells is not None:
            self.rows.append(self.cells)
            self.cells = None
        elif tag == "table":
            self.in_features = False


def test_html_holds_every_feature_row_and_is_self_contained(run_dir):
    import json

    text = (run_dir / "report.html").read_text()
    parser = _Rows()
    parser.feed(text)
    results = json.loads((run_dir / "results.json").read_text())
    assert [row[0] for row in parser.rows] == [f["name"] for f in results["features"]]
    for row, f in zip(parser.rows, results["features"], strict=True):
        if f["measured"] is not None:
            assert row[4] == f"{f['measured']:.4f}"
        if (
            f["type"] == "roundness" and f["measured"] is not None
        ):  # form: the interval reaches its noise floor lower, and stops at zero
            below = min(f["uncertainty_lower"], f["measured"])
            assert (
                row[7] == f"+{f['uncertainty']:.4f}\u00a0/ −{below:.4f}" and "noise floor" in text
            )
        elif f["uncertainty"] is not None:
            assert row[7] == f"{f['uncertainty']:.4f}"
        if f["measured"] is not None:  # issue 23: a tolerance bar on every measured row
            assert 'aria-label="tolerance bar"' in text
    assert (
        text.count("no probe qualification record for") == 1
    )  # said once, with where it was looked for
    assert "Contact errors" in text and "the features' uncertainty draws ×" in text
    assert "http://" not in text and "https://" not in text  # no network: figures are data URIs
    assert text.count("data:image/") >= 4
    # issue 23: the deviation map's colours tied to the tolerance, and said
    assert "colours span ±0.100 mm, the tightest tolerance of the job" in text
    for f in results["features"]:  # issue 23: a polar plot for each measured roundness
        if f["type"] == "roundness" and f["measured"] is not None:
            assert f'alt="polar plot of {f["name"]}"' in text and f["profile"]["filter_upr"] == 50


def test_pdf_has_pages_verdict_and_values(run_dir):
    import json

    from pypdf import PdfReader

    reader = PdfReader(run_dir / "report.pdf")
    text = "\n".join(page.extract_text() for page in reader.pages)
    results = json.loads((run_dir / "results.json").read_text())
    assert len(reader.pages) >= 2
    assert f"Page 1 of {len(reader.pages)}" in text
    for i, page in enumerate(reader.pages, 1):  # issue 23: every page marked SIMULATED, and
        lines = [line.strip() for line in page.extract_text().splitlines() if line.strip()]
        assert any("SIMULATED CELL" in line for line in lines), i
        body = [  # none that is only a heading (a figure's page has its caption too)
            line
            for line in lines
            if "SIMULATED CELL" not in line
            and not line.startswith(f"Page {i} of")
            and results["job_name"] not in line
        ]
        assert len(body) > 1, (i, body)
    assert "Part verdict" in text and results["verdict"].upper().replace("_", " ") in text.upper()
    for f in results["features"]:
        assert f["name"] in text
        if f["measured"] is not None:
            assert f"{f['measured']:.4f}" in text


def test_sections_say_when_there_is_nothing_to_show(run_dir, tmp_path):
    import json

    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    results = json.loads((copy / "results.json").read_text())
    results["features"], results["metrics"] = [], {}
    (copy / "results.json").write_text(json.dumps(results))
    (copy / "surface.ply").unlink()
    write_reports(copy, ("html",))
    text = (copy / "report.html").read_text()
    assert "lists no features" in text and "no reconstruction metrics" in text


def test_without_a_nominal_the_deviation_map_is_against_the_fitted_features(run_dir, tmp_path):
    """Issue 23: a real part has no simulator mesh; the map is then drawn against each feature's
    fitted ideal geometry, and its caption says so."""
    from metrology.outputs import RunDirectory, build_context

    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    job = (copy / "job.toml").read_text()
    assert 'generator = "obj1"' in job
    (copy / "job.toml").write_text(job.replace('generator = "obj1"', 'mesh = "gone.stl"'))
    figures = build_context(RunDirectory(copy))["figures"]
    assert figures["deviation_against"] == "fitted" and figures["deviation_map"]
    assert figures["deviation_scale"]["points"] > 0
    write_reports(copy, ("html",))
    text = (copy / "report.html").read_text()
    assert "there is no nominal model of this part" in text
    assert build_context(RunDirectory(run_dir))["figures"]["deviation_against"] == "reference"


def test_report_command_regenerates(run_dir, tmp_path, capsys):
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    (copy / "report.html").unlink()
    assert main(["report", str(copy)]) == 0
    assert (copy / "report.html").is_file() and (copy / "report.pdf").is_file()
    (tmp_path / "empty").mkdir()
    assert main(["report", str(tmp_path / "empty")]) == 1
    assert "no results.json" in capsys.readouterr().err
    assert main(["report", str(tmp_path), "--html-only"]) == 0  # a folder of runs: its latest
    assert f"latest run in {tmp_path}: {copy}" in capsys.readouterr().err


def _chromium_screenshot(page, png, tmp_path):
    if CHROMIUM is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is missing: `make test` installs Debian's chromium")
        pytest.skip("chromium not installed (make test installs it)")
    proc = subprocess.run(
        [
            CHROMIUM,
            *FLAGS,
            f"--user-data-dir={tmp_path / 'profile'}",
            "--window-size=1100,1500",
            f"--screenshot={png}",
            page.as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert png.is_file(), proc.stderr[-2000:]
    return [line for line in proc.stderr.splitlines() if ":CONSOLE" in line]


def test_the_console_check_catches_errors(tmp_path):
    page = tmp_path / "bad.html"
    page.write_text(
        "<html><body><p>x</p><script>console.error('boom'); missing();</script></body></html>"
    )
    assert _chromium_screenshot(page, tmp_path / "bad.png", tmp_path)


def test_report_renders_in_a_real_browser(run_dir, tmp_path):
    from PIL import Image

    png = tmp_path / "report.png"
    assert _chromium_screenshot(run_dir / "report.html", png, tmp_path) == []
    image = np.asarray(Image.open(png).convert("RGB")).astype(int)
    top = image[150:600]  # header, verdict and the feature table sit here at this window size
    assert (np.abs(top - 255).sum(axis=2) > 60).mean() > 0.03
    row_colours = [
        (248, 215, 215),
        (255, 241, 194),
        (220, 241, 220),
        (238, 238, 238),
    ]  # fail / indeterminate / pass fills, and the verdict box's not-measured grey
    assert any((np.abs(top - c).sum(axis=2) < 8).sum() > 500 for c in row_colours)


def test_pdf_first_page_is_not_blank(run_dir, tmp_path):
    from PIL import Image

    if shutil.which("pdftoppm") is None:
        if os.environ.get("CI"):
            pytest.fail("pdftoppm is missing: `make test` installs Debian's poppler-utils")
        pytest.skip("pdftoppm not installed")
    subprocess.run(
        [
            "pdftoppm",
            "-png",
            "-r",
            "50",
            "-f",
            "1",
            "-l",
            "1",
            str(run_dir / "report.pdf"),
            str(tmp_path / "page"),
        ],
        check=True,
    )
    page = next(tmp_path.glob("page*.png"))
    image = np.asarray(Image.open(page).convert("L")).astype(int)
    assert (image < 200).mean() > 0.02


@pytest.mark.parametrize("name", ["results.json", "job.toml", "trace.parquet", "surface.ply"])
def test_a_damaged_run_file_is_named_not_a_crash(run_dir, tmp_path, capsys, name):
    """Issue 25, item 14: `metrology report` exited 3 on a truncated results.json, job.toml,
    trace.parquet or surface.ply. Now exit 1 and the file is named."""
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    data = (copy / name).read_bytes()
    cut = data[: len(data) // 2]  # a TOML cut at a line's end still parses: end it mid-table
    (copy / name).write_bytes(cut + b"\n[cut" if name.endswith(".toml") else cut)
    assert main(["report", str(copy), "--html-only"]) == 1
    err = capsys.readouterr().err
    assert f"{copy / name}: damaged or unreadable" in err


def test_the_deviation_scale_is_the_job_s_setting_else_its_tightest_tolerance():
    from metrology.outputs.report import _deviation_scale

    features = [{"type": "diameter", "tol_plus_mm": 0.2, "tol_minus_mm": 0.05}]
    assert _deviation_scale({"features": features}) == (
        0.05,
        "the tightest tolerance of the job's features",
    )
    job = {"features": features, "report": {"deviation_scale_mm": 0.5}}
    assert _deviation_scale(job) == (0.5, "[report] deviation_scale_mm")
    assert _deviation_scale({"features": [{"type": "cone_angle", "tol_plus_deg": 1.0}]})[0] is None


def test_the_report_says_which_gp_solver_reconstructed_the_part(run_dir, tmp_path):
    """The run information names the GP: exact, or on inducing points with how many (issue 20);
    a results.json from before the stat existed reads as exact."""
    import json

    assert "mm · exact</td>" in (run_dir / "report.html").read_text()
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    results = json.loads((copy / "results.json").read_text())
    results["stats"]["gp_inducing"] = {"e_gpis": 812, "r_gpis": 1450}
    (copy / "results.json").write_text(json.dumps(results))
    write_reports(copy, ("html",))
    assert "on inducing points (E 812 / R 1450)" in (copy / "report.html").read_text()
    del results["stats"]["gp_inducing"]
    (copy / "results.json").write_text(json.dumps(results))
    write_reports(copy, ("html",))
    assert "mm · exact</td>" in (copy / "report.html").read_text()
