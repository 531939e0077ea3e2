"""`dexfruit report` on real (small) evaluations, opened in headless Chromium."""

from __future__ import annotations

import csv
import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from dexfruit.cli import main
from dexfruit.evaluation.report import (
    COLUMNS,
    OFFSET_BINS_MM,
    Evaluation,
    build_report,
    load_evaluation,
    success_by_offset,
    table1_markdown,
    table_rows,
)

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"


@pytest.fixture(scope="module")
def evaluations(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """The expert and the fixed-width grasp, 2 fresh medium strawberries and 1 regrasp."""
    root = tmp_path_factory.mktemp("evals")
    out = []
    for controller in ("expert", "scripted-fixed"):
        out.append(root / controller)
        argv = ["evaluate", "--controller", controller, "--fruit", "strawberry"]
        argv += ["--sizes", "medium", "--fresh", "2", "--trials", "1", "--seed", "40"]
        argv += ["--image-size", "32", "--tactile-size", "32", "--no-progress"]
        assert main([*argv, "--out", str(out[-1])]) == 0
    return out


def test_report_writes_table_one_figures_and_clips(evaluations: list[Path], tmp_path: Path):
    report = tmp_path / "report"
    assert main(["report", *map(str, evaluations), "--out", str(report)]) == 0
    rows = list(csv.DictReader((report / "table1.csv").open()))
    strawberry = [(f, m) for f, m in COLUMNS if f == "strawberry"]
    assert [(r["method"], r["fruit"], r["metric"]) for r in rows] == [
        (method, f, m) for method in ("expert", "scripted-fixed") for f, m in strawberry
    ]
    success = {r["method"]: r for r in rows if r["metric"] == "success"}
    assert success["expert"]["value_pct"] == "100.0" and success["expert"]["attempts"] == "2"
    assert float(success["expert"]["ci95_low_pct"]) < 100.0  # two trials prove little
    table = (report / "table1.md").read_text()
    assert "Expert (teleop reference)" in table and "Scripted fixed width" in table
    for name in ("success_by_size.png", "damage.png", "clip-expert-strawberry-medium.gif"):
        assert (report / name).stat().st_size > 1000


def test_a_report_without_clips_says_where_they_are(evaluations: list[Path], tmp_path: Path):
    report = tmp_path / "report"
    assert main(["report", *map(str, evaluations), "--out", str(report), "--no-clips"]) == 0
    assert not list(report.glob("clip-*.gif"))
    assert (
        "each evaluation folder keeps its own in <code>clips/</code>"
        in (report / "index.html").read_text()
    )


def page_checks(index: Path, tmp_path: Path) -> tuple[dict[str, str], str]:
    """Open a report page in headless Chromium: its self-check (images, broken images,
    errors) and the page as the browser built it."""
    assert Path(CHROMIUM).exists(), "Chromium is missing: `make setup` installs it"
    flags = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        f"--user-data-dir={tmp_path / 'profile'}",
        "--virtual-time-budget=5000",
        "--dump-dom",
    ]
    done = subprocess.run(
        [CHROMIUM, *flags, index.as_uri()], capture_output=True, text=True, timeout=120, check=True
    )
    body = re.search(r"</head><body([^>]*)>", done.stdout)
    assert body, done.stderr[-2000:]
    return dict(re.findall(r'data-([a-z-]+)="(\d+)"', body.group(1))), done.stdout


def test_report_page_loads_offline_in_chromium(evaluations: list[Path], tmp_path: Path):
    report = tmp_path / "report"
    assert main(["report", *map(str, evaluations), "--out", str(report)]) == 0
    checks, page = page_checks(report / "index.html", tmp_path)
    assert checks == {"images": "4", "broken-images": "0", "errors": "0"}, checks
    table = re.search(r'<table id="table1">(.*?)</table>', page, re.S).group(1)
    assert table.count("<tr>") == 3 and table.count("<td>") == 2 * len(COLUMNS)
    assert "[paper" not in table  # no paper row for these controllers


def test_table_one_puts_the_papers_figures_beside_ours_and_bolds_the_best() -> None:
    summary = {"fruit": "strawberry", "success_rate": 0.5, "success_ci95": [0.3, 0.7]}
    summary |= {"successes": 12, "attempts": 24, "stiffness_pct": 97.0, "bruise_pct": 0.1}
    ours = Evaluation(Path("ours"), "dexfruit", summary)
    touch = summary | {"success_rate": 0.75, "successes": 18, "bruise_pct": 0.3}
    evaluations = [ours, Evaluation(Path("touch"), "touch", touch)]
    table = table1_markdown(evaluations, table_rows(evaluations)).splitlines()
    assert table[2] == (
        "| Ours (dexfruit switch) | 50 % (12/24) [paper 95 %] | **97 %** [paper 80 %] "
        "| **0.10 %** [paper 0.00 %] | - | - | - |"
    )
    assert table[3] == (
        "| Touch | **75 % (18/24)** [paper 91 %] | **97 %** [paper 78 %] "
        "| 0.30 % [paper -1.75 %] | - | - | - |"
    )


def _summary_in(folder: Path, start_spread: float) -> Path:
    """A written summary.json of `touch` on strawberries in a world of that spread."""
    summary = {"fruit": "strawberry", "method": "touch", "success_rate": 1.0}
    summary |= {"success_ci95": [0.9, 1.0], "successes": 24, "attempts": 24}
    summary |= {"stiffness_pct": 99.0, "bruise_pct": 0.0}
    summary["provenance"] = {"config": {"rollout": {"start_spread": start_spread}}}
    folder.mkdir()
    (folder / "summary.json").write_text(json.dumps(summary))
    return folder


def test_a_start_spread_world_gets_no_paper_figures_and_is_not_mixed(tmp_path: Path) -> None:
    spread = load_evaluation(_summary_in(tmp_path / "spread", 0.03))
    fixed = load_evaluation(_summary_in(tmp_path / "fixed", 0.0))
    assert spread.start_spread == 0.03 and fixed.start_spread == 0.0
    assert all(r["paper_pct"] is None for r in table_rows([spread]))
    assert all(r["paper_pct"] is not None for r in table_rows([fixed]))
    with pytest.raises(ValueError, match="different worlds"):
        build_report([spread.path, tmp_path / "fixed"], tmp_path / "report")
    assert not (tmp_path / "report").exists()  # refused before anything was written


def test_a_start_spread_report_shows_success_against_where_the_fruit_stood(tmp_path: Path):
    evaluation = tmp_path / "expert-spread"
    argv = ["evaluate", "--controller", "expert", "--fruit", "strawberry", "--sizes", "medium"]
    argv += ["--fresh", "3", "--trials", "0", "--seed", "40", "--start-spread", "0.03"]
    argv += ["--image-size", "32", "--tactile-size", "32", "--clips", "0", "--no-progress"]
    assert main([*argv, "--out", str(evaluation)]) == 0
    counts = success_by_offset(load_evaluation(evaluation))
    records = [json.loads(line) for line in (evaluation / "records.jsonl").open()]
    distances = [float(np.hypot(*r["start_offset_mm"])) for r in records]
    rings = [sum(d >= edge for edge in OFFSET_BINS_MM[1:-1]) for d in distances]
    assert [n for _, n in counts] == [rings.count(i) for i in range(len(counts))]
    assert sum(k for k, _ in counts) == 3  # the expert places all three
    report = tmp_path / "report"
    assert main(["report", str(evaluation), "--out", str(report), "--no-clips"]) == 0
    page = (report / "index.html").read_text()
    assert "Success against where the fruit stood" in page and "[paper" not in page
    assert "World: the fruit stands anywhere within 30 mm" in page
    assert (report / "success_by_offset.png").stat().st_size > 1000


def test_a_fixed_world_report_has_no_offset_section(evaluations: list[Path], tmp_path: Path):
    report = tmp_path / "report"
    assert main(["report", *map(str, evaluations), "--out", str(report), "--no-clips"]) == 0
    assert "Success against" not in (report / "index.html").read_text()
    assert not (report / "success_by_offset.png").exists()
