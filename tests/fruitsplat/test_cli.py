"""`fruitsplat run` and `fruitsplat compare` end to end on small simulated scans."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dexfruit.fruitsplat.cli import main
from dexfruit.fruitsplat.ply import read_ply
from dexfruit.sim.config import ScanConfig
from dexfruit.sim.scan import scan_fruit

REPORT_KEYS = {"bruise_pct", "bruise_pct_area", "n_gaussians", "psnr"}


@pytest.fixture(scope="module")
def scans(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("scans")
    out = {}
    for name, grasps in (("fresh", 0), ("damaged", 6)):
        out[name] = root / name
        scan_fruit("strawberry", "large", 3, out[name], grasps, ScanConfig(24, 96), False)
    return out


def _run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(args)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_run_with_known_poses_then_compare(
    scans: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    runs = {}
    for name, scan in scans.items():
        runs[name] = tmp_path / name
        code, out, err = _run(
            [
                "run",
                str(scan / "images"),
                "--out",
                str(runs[name]),
                "--poses",
                str(scan / "transforms.json"),
                "--quick",
                "--steps",
                "150",
                "--json",
                "--no-progress",
            ],
            capsys,
        )
        assert code == 0, err
        printed = json.loads(out)
        assert set(printed) >= REPORT_KEYS
        report = json.loads((runs[name] / "report.json").read_text())
        assert set(report) >= REPORT_KEYS
        assert report["n_gaussians"] == len(read_ply(runs[name] / "splat.ply"))
        assert report["psnr"] > 15.0
        assert (runs[name] / "index.html").exists()
        assert (runs[name] / "masks" / "fruit").is_dir()
    code, out, err = _run(["compare", str(runs["fresh"]), str(runs["damaged"]), "--json"], capsys)
    assert code == 0, err
    result = json.loads(out)
    for part in ("pre", "post", "delta"):
        assert {"bruise_pct", "bruise_pct_area"} <= set(result[part])
    assert result["delta"]["bruise_pct_area"] > 0.0  # the squeezed fruit shows more bruise
    assert (runs["damaged"] / "compare.html").exists()


def test_known_poses_give_frames_evenly_and_the_report_counts_what_was_used(
    scans: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--frames applies to a poses file as to a video: the run takes that many of the frames
    it lists, evenly spread, and its report and transforms.json count those."""
    scan, out = scans["fresh"], tmp_path / "run"
    argv = ["run", str(scan / "images"), "--poses", str(scan / "transforms.json")]
    code, _, err = _run(
        [*argv, "--out", str(out), "--frames", "9", "--quick", "--steps", "20", "--no-progress"],
        capsys,
    )
    assert code == 0, err
    report = json.loads((out / "report.json").read_text())
    assert report["poses"] == "known" and report["listed"] == 24
    assert report["n_frames"] == 9 and report["n_train"] == 8  # one of 8 is held out
    used = [
        Path(f["file_path"]).name
        for f in json.loads((out / "transforms.json").read_text())["frames"]
    ]
    assert used == [f"frame_{i:05d}.png" for i in (0, 3, 6, 9, 12, 14, 17, 20, 23)]
    assert sorted(p.name for p in (out / "frames").iterdir()) == used
    assert json.loads((out / "config.json").read_text())["n_frames"] == 9


def test_run_from_video_with_sfm(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # SIFT needs ~6 degrees between frames of a small fruit: a 60-frame orbit at 160 px.
    scan_fruit("strawberry", "large", 3, tmp_path / "scan", 0, ScanConfig(60, 160), False)
    out_dir = tmp_path / "video"
    code, out, err = _run(
        [
            "run",
            str(tmp_path / "scan" / "video.mp4"),
            "--out",
            str(out_dir),
            "--frames",
            "60",
            "--quick",
            "--steps",
            "60",
            "--json",
            "--no-progress",
        ],
        capsys,
    )
    assert code == 0, err
    report = json.loads((out_dir / "report.json").read_text())
    assert report["poses"] == "sfm" and report["registered"] >= 36
    assert (out_dir / "transforms.json").exists()


@pytest.mark.parametrize(
    "command", [[], ["run"], ["compare"], ["train-bruise-model"], ["export-bruise-dataset"]]
)
def test_every_help_page_renders(command: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main([*command, "--help"])
    assert exit_info.value.code == 0
    page = capsys.readouterr().out
    assert "usage: fruitsplat" in page and "%%" not in page
