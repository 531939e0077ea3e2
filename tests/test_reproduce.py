"""`dexfruit reproduce` on the smoke profile: every stage for real (demos, a trained policy,
the protocol, turntable scans of the handled fruit, FruitSplat, the report page), then a
second call that finds every stage done."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from test_report import page_checks

from dexfruit.cli import main
from dexfruit.data import EpisodeStore
from dexfruit.evaluation.reproduce import PROFILES, SHIPPED_MODELS, reproduce, shipped_policy
from dexfruit.policy.checkpoint import read_meta, resolve_checkpoint

FRUIT = "strawberry"


@pytest.fixture(scope="module")
def smoke(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("reproduce") / "smoke"
    argv = ["reproduce", "--profile", "smoke", "--out", str(out), "--jobs", "1", "--no-progress"]
    assert main(argv) == 0
    return out


def _records(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "records.jsonl").read_text().splitlines()]


def test_every_stage_leaves_its_results(smoke: Path) -> None:
    profile = PROFILES["smoke"]
    with EpisodeStore.open(smoke / "demos" / f"{FRUIT}.zarr", mode="r") as store:
        assert store.n_episodes == profile.demos.episodes
    run = smoke / "runs" / f"{FRUIT}-dexfruit"
    assert read_meta(resolve_checkpoint(run))["epoch"] + 1 == profile.policy_overrides["epochs"]
    for method in (*profile.variants, *profile.baselines):
        summary = json.loads((smoke / "eval" / f"{method}-{FRUIT}" / "summary.json").read_text())
        assert summary["complete"] and summary["attempts"] == profile.fresh
        assert summary["sizes"]["medium"]["regrasp"]["attempts"] == profile.trials
    policy = json.loads((smoke / "eval" / f"dexfruit-{FRUIT}" / "summary.json").read_text())
    assert Path(policy["provenance"]["checkpoint"]["path"]).is_relative_to(run)
    for name in ("index.html", "table1.md", "table1.csv", "success_by_size.png", "damage.png"):
        assert (smoke / "report" / name).stat().st_size > 0


def test_the_scanned_fruit_is_the_one_its_regrasps_handled(smoke: Path) -> None:
    series = [r for r in _records(smoke / "eval" / f"dexfruit-{FRUIT}") if r["kind"] == "regrasp"]
    scans = smoke / "scans" / f"{FRUIT}-dexfruit"
    truth = {
        label: json.loads((scans / label / "ground_truth.json").read_text())
        for label in ("before", "after")
    }
    assert truth["before"]["fruit"] == truth["after"]["fruit"] == series[-1]["fruit"]
    assert truth["before"]["bruised_surface_pct"] == 0.0
    assert truth["after"]["bruised_surface_pct"] == pytest.approx(series[-1]["bruise_pct"])
    summary = json.loads((smoke / "fruitsplat" / f"{FRUIT}-dexfruit" / "summary.json").read_text())
    assert summary["true_bruise_pct"] == {
        label: truth[label]["bruised_surface_pct"] for label in ("before", "after")
    }
    assert all(0.0 <= v <= 100.0 for v in summary["fruitsplat_bruise_pct"].values())
    assert all(v > 15.0 for v in summary["psnr"].values())  # a splat of the fruit, not noise


def test_the_report_page_shows_the_scans_and_loads_offline(smoke: Path, tmp_path: Path) -> None:
    checks, page = page_checks(smoke / "report" / "index.html", tmp_path)
    # Two charts, a clip per method, the handled fruit before and after.
    assert checks == {"images": "6", "broken-images": "0", "errors": "0"}, checks
    table = re.search(r'<table id="fruitsplat">(.*?)</table>', page, re.S).group(1)
    assert table.count("<td>") == 8
    assert (smoke / "report" / f"fruitsplat-{FRUIT}-dexfruit.html").stat().st_size > 1000


def test_a_second_call_finds_every_stage_done(smoke: Path, capsys: pytest.CaptureFixture) -> None:
    kept = [
        smoke / "eval" / f"dexfruit-{FRUIT}" / "records.jsonl",
        resolve_checkpoint(smoke / "runs" / f"{FRUIT}-dexfruit") / "ema.safetensors",
        smoke / "scans" / f"{FRUIT}-dexfruit" / "after" / "ground_truth.json",
        smoke / "fruitsplat" / f"{FRUIT}-dexfruit" / "after" / "splat.ply",
    ]
    before = [p.stat().st_mtime_ns for p in kept]
    capsys.readouterr()
    assert main(["reproduce", "--profile", "smoke", "--out", str(smoke), "--no-progress"]) == 0
    said = capsys.readouterr().out
    assert [p.stat().st_mtime_ns for p in kept] == before
    assert "training" not in said and "replaying" not in said and "report:" in said


def test_a_folder_of_another_profile_is_refused(smoke: Path) -> None:
    saved = (smoke / "profile.json").read_text()
    with pytest.raises(ValueError, match="its profile differs"):
        reproduce(PROFILES["demo"], smoke)
    assert (smoke / "profile.json").read_text() == saved


def test_shipped_policies_are_used_only_where_they_fit_the_cameras() -> None:
    shipped = shipped_policy(FRUIT, "dexfruit", 96)
    assert shipped == SHIPPED_MODELS / FRUIT / "dexfruit"
    assert shipped_policy(FRUIT, "dexfruit", 32) is None  # trained on 96 px frames
    assert shipped_policy("tomato", "state", 96) is None  # the simulator-only diagnostic
    assert shipped_policy(FRUIT, "vision", 96, models=SHIPPED_MODELS / "none") is None
