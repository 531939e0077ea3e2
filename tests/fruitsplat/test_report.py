"""Run reports and before/after comparisons: numbers recomputed from PLYs, self-contained HTML."""

from __future__ import annotations

import base64
import io
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from dexfruit.fruitsplat.analysis import BruiseThresholds, bruise_metrics
from dexfruit.fruitsplat.errors import FruitSplatError
from dexfruit.fruitsplat.ply import write_ply
from dexfruit.fruitsplat.report import (
    N_VIEWS,
    VIEW_SIZE,
    compare_runs,
    orbit_cameras,
    write_run_report,
)
from dexfruit.fruitsplat.splat import GaussianSplat

PNG = re.compile(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"')


def sphere_splat(bruised_above: float, n: int = 600, seed: int = 0) -> GaussianSplat:
    """Gaussians on a 5 cm sphere, bruised where the surface normal's x exceeds the bound."""
    g = torch.Generator().manual_seed(seed)
    normals = torch.nn.functional.normalize(torch.randn(n, 3, generator=g), dim=1)
    sh = torch.zeros(n, 1, 3)
    sh[:, 0] = torch.tensor([1.0, 0.2, -0.5])
    return GaussianSplat(
        means=0.05 * normals + torch.tensor([0.1, 0.0, 0.0]),
        quats=torch.randn(n, 4, generator=g),
        log_scales=torch.full((n, 3), math.log(0.006)),
        opacity_logits=torch.full((n,), 3.0),
        sh=sh,
        fruit_logits=torch.full((n,), 4.0),
        bruise_logits=torch.where(normals[:, 0] > bruised_above, 4.0, -4.0),
    )


def make_run(run_dir: Path, splat: GaussianSplat, psnr: float) -> Path:
    write_ply(run_dir / "splat.ply", splat)
    return write_run_report(run_dir, bruise_metrics(splat), {"psnr": psnr})


def pngs(page: str) -> list[np.ndarray]:
    return [np.asarray(Image.open(io.BytesIO(base64.b64decode(m)))) for m in PNG.findall(page)]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("runs")
    make_run(root / "pre", sphere_splat(0.8), 31.0)
    make_run(root / "post", sphere_splat(0.3), 29.5)
    return root / "pre", root / "post"


def test_run_report_writes_json_and_page(runs: tuple[Path, Path]) -> None:
    pre, _ = runs
    report = json.loads((pre / "report.json").read_text())
    assert report["psnr"] == 31.0 and report["n_gaussians"] == 600
    assert report["thresholds"] == {
        "fruit": 0.5,
        "bruise": 0.3,
        "min_opacity": 1 / 255,
        "box": None,
    }
    page = (pre / "index.html").read_text()
    (image,) = pngs(page)
    assert image.shape == (2 * VIEW_SIZE, N_VIEWS * VIEW_SIZE, 3)
    assert f"{report['bruise_pct']:.2f}" in page and "area-weighted" in page
    assert "<th>delta" not in page


def test_compare_runs(runs: tuple[Path, Path], tmp_path: Path) -> None:
    pre, post = runs
    result = compare_runs(pre, post, tmp_path / "cmp")
    assert set(result) == {"pre", "post", "delta"}
    assert set(result["delta"]) == {"bruise_pct", "bruise_pct_area"}
    for key in ("bruise_pct", "bruise_pct_area"):
        assert result["delta"][key] > 10.0
        assert result["delta"][key] == pytest.approx(result["post"][key] - result["pre"][key])
    assert (result["pre"]["psnr"], result["post"]["psnr"]) == (31.0, 29.5)
    assert result["pre"]["run_dir"] == str(pre)
    assert json.loads((tmp_path / "cmp" / "compare.json").read_text()) == result

    page = (tmp_path / "cmp" / "compare.html").read_text()
    images = pngs(page)
    assert len(images) == 2 and "<th>delta" in page
    assert f"{result['delta']['bruise_pct_area']:+.2f}" in page
    # The heat row (bottom) is redder after handling: more of the fruit shows as bruised.
    red = [(im[VIEW_SIZE:, :, 0].astype(int) - im[VIEW_SIZE:, :, 1]).clip(0).sum() for im in images]
    assert red[1] > 1.5 * red[0]


def test_compare_runs_thresholds(runs: tuple[Path, Path], tmp_path: Path) -> None:
    pre, post = runs
    # Bruise logits are +-4 (P = 0.982): above a 0.99 threshold nothing is bruised.
    result = compare_runs(pre, post, tmp_path, thresholds=BruiseThresholds(bruise=0.99))
    assert result["pre"]["thresholds"]["bruise"] == 0.99
    assert result["pre"]["n_bruised"] == result["post"]["n_bruised"] == 0
    assert result["delta"] == {"bruise_pct": 0.0, "bruise_pct_area": 0.0}


def test_compare_uses_pre_reports_thresholds(tmp_path: Path) -> None:
    splat = sphere_splat(0.5)
    write_ply(tmp_path / "pre" / "splat.ply", splat)
    strict = bruise_metrics(splat, BruiseThresholds(fruit=0.99))  # P(fruit) = 0.982: none kept
    write_run_report(tmp_path / "pre", strict, {"psnr": 30.0})
    make_run(tmp_path / "post", splat, 30.0)
    result = compare_runs(tmp_path / "pre", tmp_path / "post")
    assert result["post"]["thresholds"]["fruit"] == 0.99 and result["post"]["n_fruit"] == 0
    # Without out_dir the comparison is written next to the later scan.
    assert json.loads((tmp_path / "post" / "compare.json").read_text()) == result
    assert (tmp_path / "post" / "compare.html").is_file()


def test_empty_splat_still_reports(tmp_path: Path) -> None:
    empty = sphere_splat(0.5, n=0)
    make_run(tmp_path, empty, 0.0)
    report = json.loads((tmp_path / "report.json").read_text())
    assert (report["n_gaussians"], report["n_fruit"], report["bruise_pct_area"]) == (0, 0, 0.0)
    (image,) = pngs((tmp_path / "index.html").read_text())
    assert (image == 255).all()  # white background only


def test_missing_inputs_are_named(runs: tuple[Path, Path], tmp_path: Path) -> None:
    pre, _ = runs
    with pytest.raises(FruitSplatError, match=re.escape(str(tmp_path / "nope"))):
        compare_runs(pre, tmp_path / "nope")
    (tmp_path / "half").mkdir()
    write_ply(tmp_path / "half" / "splat.ply", sphere_splat(0.8, n=10))
    with pytest.raises(FruitSplatError, match=re.escape(str(tmp_path / "half" / "report.json"))):
        compare_runs(tmp_path / "half", pre)
    (tmp_path / "half" / "report.json").write_text('{"thresholds": {"fruit": 2.0}}')
    with pytest.raises(FruitSplatError, match="report.json has unusable thresholds"):
        compare_runs(tmp_path / "half", pre)
    (tmp_path / "half" / "report.json").write_text("{not json")
    with pytest.raises(FruitSplatError, match="report.json is not valid JSON"):
        compare_runs(tmp_path / "half", pre)
    with pytest.raises(FruitSplatError, match="splat.ply does not exist"):
        write_run_report(tmp_path / "empty", {"bruise_pct": 0.0}, {})
    with pytest.raises(ValueError, match="psnr"):
        write_run_report(pre, {"psnr": 1.0}, {"psnr": 2.0})


def test_orbit_cameras_look_at_the_centre() -> None:
    center = np.array([0.1, -0.2, 0.3])
    poses = orbit_cameras(center, 2.0, 4, 64, 48, 60.0, elevation_deg=30.0)
    assert len(poses) == 4
    for viewmat, K in poses:
        R, t = viewmat[:3, :3], viewmat[:3, 3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        eye = -R.T @ t
        assert np.linalg.norm(eye - center) == pytest.approx(2.0)
        assert eye[2] - center[2] == pytest.approx(2.0 * math.sin(math.radians(30.0)))
        np.testing.assert_allclose(K @ (R @ center + t) / 2.0, [32.0, 24.0, 1.0])
        above = K @ (R @ (center + [0.0, 0.0, 0.1]) + t)
        assert above[1] / above[2] < 24.0  # world up is image up (OpenCV y points down)
        assert K[0, 0] == pytest.approx(32.0 / math.tan(math.radians(30.0)))
