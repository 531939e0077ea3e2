"""`fruitsplat run` and `fruitsplat compare` end to end on small simulated scans."""

from __future__ import annotations

import json
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from dexfruit.fruitsplat.cli import main
from dexfruit.fruitsplat.ply import read_ply
from dexfruit.sim.scan import ScanConfig, scan_fruit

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
    mixed = ["run", str(scans["fresh"] / "images"), "--out", str(tmp_path / "mixed"), "--quick"]
    code, _, err = _run([*mixed, "--poses", str(scans["damaged"] / "transforms.json")], capsys)
    assert code == 2 and "is not in" in err  # the poses file's frames are another scan's
    code, out, err = _run(["compare", str(runs["fresh"]), str(runs["damaged"]), "--json"], capsys)
    assert code == 0, err
    result = json.loads(out)
    for part in ("pre", "post", "delta"):
        assert {"bruise_pct", "bruise_pct_area"} <= set(result[part])
    assert result["delta"]["bruise_pct_area"] > 0.0  # the squeezed fruit shows more bruise
    assert (runs["damaged"] / "compare.html").exists()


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


def test_corrupt_video_fails_clearly_without_a_result(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    video = tmp_path / "broken.mp4"
    video.write_bytes(np.random.default_rng(0).bytes(5000))
    code, _, err = _run(["run", str(video), "--out", str(tmp_path / "out"), "--quick"], capsys)
    assert code == 2
    assert "broken.mp4" in err and "Traceback" not in err
    assert not (tmp_path / "out" / "report.json").exists()
    assert not (tmp_path / "out" / "splat.ply").exists()

    # Into a folder holding an earlier run: refused without --overwrite; with it, the
    # failed run puts the earlier results back untouched.
    earlier = {name: f"earlier {name}" for name in ("report.json", "splat.ply", "index.html")}
    for name, text in earlier.items():
        (tmp_path / "out" / name).write_text(text)
    code, _, err = _run(["run", str(video), "--out", str(tmp_path / "out"), "--quick"], capsys)
    assert code == 2 and "--overwrite" in err
    argv = ["run", str(video), "--out", str(tmp_path / "out"), "--quick", "--overwrite"]
    code, _, err = _run(argv, capsys)
    assert code == 2 and "broken.mp4" in err
    assert {n: (tmp_path / "out" / n).read_text() for n in earlier} == earlier
    assert not list((tmp_path / "out").glob("*.previous"))


def test_video_without_fruit_fails_clearly(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = np.random.default_rng(0)
    frames = np.full((30, 96, 96, 3), 200, dtype=np.uint8)
    frames += rng.integers(0, 8, frames.shape, dtype=np.uint8)  # a plain, slightly noisy wall
    video = tmp_path / "wall.mp4"
    iio.imwrite(video, frames, fps=10, codec="libx264", macro_block_size=1)
    code, _, err = _run(["run", str(video), "--out", str(tmp_path / "out"), "--quick"], capsys)
    assert code == 2
    assert "fruit" in err.lower()
    assert not (tmp_path / "out" / "report.json").exists()


@pytest.mark.parametrize(
    "command", [[], ["run"], ["compare"], ["train-bruise-model"], ["export-bruise-dataset"]]
)
def test_every_help_page_renders(command: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main([*command, "--help"])
    assert exit_info.value.code == 0
    assert "usage: fruitsplat" in capsys.readouterr().out
