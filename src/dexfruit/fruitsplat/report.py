"""Run reports and before/after comparisons: JSON for scripts, one HTML page for people.

A run folder holds `splat.ply` and `report.json` (the metrics plus whatever the pipeline
adds, e.g. `psnr`). Comparisons recompute both bruise % from the two PLYs with one set of
thresholds, so a difference never comes from the runs having used different ones. The
HTML pages are self-contained (renders embedded as base64 PNG) so they can be mailed or
archived as one file; the single-run page and the comparison page are built by the same
code.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
from dataclasses import asdict
from pathlib import Path

import numpy as np
from PIL import Image

from dexfruit.files import atomic_output
from dexfruit.fruitsplat.analysis import (
    BruiseThresholds,
    bruise_metrics,
    compare_metrics,
    enclosing_sphere,
    fruit_mask,
)
from dexfruit.fruitsplat.cameras import look_at
from dexfruit.fruitsplat.errors import FruitSplatError
from dexfruit.fruitsplat.evaluate import render_pose
from dexfruit.fruitsplat.ply import read_ply
from dexfruit.fruitsplat.splat import GaussianSplat

N_VIEWS = 4
VIEW_SIZE = 256
"""Width and height in pixels of each orbit render in the HTML pages."""
FOV_DEG = 40.0
ELEVATION_DEG = 25.0
BRUISE_RGB = np.array([230.0, 40.0, 20.0])
"""Colour of certain bruise in the heat renders; the fruit's own colour shows as grey."""

_ROWS = (
    ("bruise_pct", "Bruise % (count of Gaussians, as the paper)"),
    ("bruise_pct_area", "Bruise % (area-weighted)"),
    ("n_gaussians", "Gaussians"),
    ("n_fruit", "Fruit Gaussians kept"),
    ("n_bruised", "Bruised Gaussians"),
    ("psnr", "PSNR (dB)"),
)
_NOTE = (
    "Both figures use the Gaussians kept as fruit: opacity at least min_opacity, P(fruit) "
    "above the fruit threshold and, if a box is set, centre inside it. The count-based "
    "figure (the paper's) is the share of them with P(bruise) above the bruise threshold; "
    "it depends on how finely the optimiser split each region, since a bruise drawn by "
    "many small Gaussians counts more than one drawn by a few large ones, and hidden "
    "Gaussians inside the fruit count as much as its skin. The area-weighted figure weights "
    "each Gaussian by the surface it shows: its rendered weight in 42 views of the fruit "
    "spread evenly over a sphere. Hidden Gaussians show nothing and splitting a Gaussian "
    "leaves the render, so the weights, unchanged: it is the better measure of bruised "
    "surface. Renders orbit the fruit: colour above; below, "
    "the fruit in grey and, in red, the rendered probability that it is bruised."
)


def orbit_cameras(
    center: np.ndarray,
    radius: float,
    n: int,
    width: int,
    height: int,
    fov_deg: float,
    elevation_deg: float = ELEVATION_DEG,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """`n` (viewmat, K) pairs evenly spaced on a circle around `center`, looking at it.

    viewmat is the (4, 4) world-to-camera matrix in OpenCV axes (x right, y down, z
    forward), K the (3, 3) pinhole intrinsics with a horizontal field of view `fov_deg`.
    World +z is up (nerfstudio's and MuJoCo's convention); the cameras sit
    `elevation_deg` above the horizontal plane through `center`, `radius` away from it.
    """
    center = np.asarray(center, dtype=np.float64)
    focal = 0.5 * width / math.tan(math.radians(fov_deg) / 2)
    K = np.array([[focal, 0.0, width / 2], [0.0, focal, height / 2], [0.0, 0.0, 1.0]])
    up = np.array([0.0, 0.0, 1.0])
    elev = math.radians(elevation_deg)
    poses = []
    for i in range(n):
        azim = 2 * math.pi * i / n
        offset = np.array([math.cos(azim), math.sin(azim), 0.0]) * math.cos(elev)
        eye = center + radius * (offset + up * math.sin(elev))
        poses.append((look_at(eye, center, up), K.copy()))
    return poses


def _framing(splat: GaussianSplat, thresholds: BruiseThresholds) -> tuple[np.ndarray, float]:
    """Centre and orbit radius that frame the fruit Gaussians (all of them if none is fruit)."""
    s = splat.detach()
    if len(s) == 0:
        return np.zeros(3), 1.0  # nothing to frame: the page shows empty renders
    keep = fruit_mask(s, thresholds)
    centre, radius = enclosing_sphere(s.select(keep) if keep.any() else s)
    return centre.double().numpy(), 1.15 * radius / math.sin(math.radians(FOV_DEG) / 2)


def _heat(view: dict[str, np.ndarray], fruit_threshold: float) -> np.ndarray:
    """(H, W, 3) uint8: the render in grey, red where the fruit is rendered bruised.

    The bruise channel is divided by the fruit channel (both composited with the same
    weights), giving P(bruise | fruit) per pixel, so a half-transparent edge of the fruit
    does not look less bruised than its middle.
    """
    grey = view["rgb"].astype(np.float64) @ np.array([0.299, 0.587, 0.114])
    fruit, bruise = view["fruit"], view["bruise"]
    weight = np.where(fruit > fruit_threshold, bruise / np.maximum(fruit, 1e-6), 0.0)
    weight = np.clip(weight, 0.0, 1.0)[..., None]
    return np.round(grey[..., None] * (1.0 - weight) + BRUISE_RGB * weight).astype(np.uint8)


def _figure(splat: GaussianSplat, thresholds: BruiseThresholds) -> str:
    """Base64 PNG: orbit renders of the fruit, colour above, bruise heat below."""
    center, radius = _framing(splat, thresholds)
    top, bottom = [], []
    for viewmat, K in orbit_cameras(center, radius, N_VIEWS, VIEW_SIZE, VIEW_SIZE, FOV_DEG):
        view = render_pose(splat, viewmat, K, VIEW_SIZE, VIEW_SIZE)
        top.append(view["rgb"])
        bottom.append(_heat(view, thresholds.fruit))
    grid = np.concatenate([np.concatenate(top, 1), np.concatenate(bottom, 1)], 0)
    buffer = io.BytesIO()
    Image.fromarray(grid).save(buffer, format="PNG")
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def _cell(value: object) -> str:
    """A table cell: floats to 2 decimals, None as a dash."""
    if value is None:
        return "&ndash;"
    if isinstance(value, float):
        return f"{value:.2f}"
    return html.escape(str(value))


def _page(
    title: str,
    runs: dict[str, tuple[GaussianSplat, dict]],
    delta: dict | None,
    thresholds: BruiseThresholds,
) -> str:
    """The HTML page for one run or for pre vs post: renders, a table, the metrics note."""
    labels = list(runs)
    head = "".join(f"<th>{html.escape(label)}</th>" for label in labels)
    head += "<th>delta (post &minus; pre)</th>" if delta is not None else ""
    rows = []
    for key, name in _ROWS:
        cells = "".join(f"<td>{_cell(metrics.get(key))}</td>" for _, metrics in runs.values())
        if delta is not None:
            cells += f"<td>{f'{delta[key]:+.2f}' if key in delta else ''}</td>"
        rows.append(f"<tr><th>{name}</th>{cells}</tr>")
    settings = ", ".join(
        f"{k} = {'none' if v is None else f'{v:.4g}'}" for k, v in asdict(thresholds).items()
    )
    figures = "".join(
        f'<h2>{html.escape(label)}</h2><img alt="{html.escape(label)} renders" '
        f'src="data:image/png;base64,{_figure(splat, thresholds)}">'
        for label, (splat, _) in runs.items()
    )
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>
body {{ font-family: sans-serif; margin: 2em; max-width: 72em; }}
table {{ border-collapse: collapse; }} td, th {{ border: 1px solid #ccc; padding: 0.3em 0.8em; }}
td {{ text-align: right; }} img {{ max-width: 100%; }} p {{ max-width: 50em; }}
</style></head><body>
<h1>{html.escape(title)}</h1>
<table><tr><th></th>{head}</tr>
{"".join(rows)}
</table>
<p>Thresholds: {settings}.</p>
<p>{_NOTE}</p>
{figures}
</body></html>
"""


def _write_text(path: Path, text: str) -> None:
    with atomic_output(path) as f:
        f.write(text.encode("utf-8"))


def _load_run(run_dir: Path) -> tuple[GaussianSplat, dict]:
    """The splat and report.json of a run folder; FruitSplatError names what is missing."""
    run_dir = Path(run_dir)
    for path in (run_dir, run_dir / "splat.ply", run_dir / "report.json"):
        if not path.exists():
            raise FruitSplatError(
                f"{path} does not exist; a run folder holds splat.ply and "
                "report.json, as the fruitsplat pipeline writes them"
            )
    try:
        report = json.loads((run_dir / "report.json").read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise FruitSplatError(f"{run_dir / 'report.json'} is not valid JSON ({err})") from err
    if not isinstance(report, dict):
        raise FruitSplatError(f"{run_dir / 'report.json'} is not a JSON object")
    return read_ply(run_dir / "splat.ply"), report


def _thresholds(report: dict, source: Path) -> BruiseThresholds:
    """The thresholds a report was computed with (the defaults if it does not say)."""
    recorded = report.get("thresholds")
    if recorded is None:
        return BruiseThresholds()
    try:
        return BruiseThresholds(**recorded)
    except (TypeError, ValueError) as err:
        raise FruitSplatError(f"{source} has unusable thresholds {recorded} ({err})") from err


def compare_runs(
    pre_dir: Path,
    post_dir: Path,
    out_dir: Path | None = None,
    thresholds: BruiseThresholds | None = None,
) -> dict:
    """Before vs after handling: both bruise % recomputed from the two PLYs.

    `thresholds` default to those recorded in pre's report.json (else the defaults) and
    apply to both runs. PSNR is taken from each report.json (None if absent). Writes
    compare.json (the returned dict) and compare.html to `out_dir`, by default `post_dir`
    (the comparison belongs with the later scan).
    """
    if Path(pre_dir).resolve() == Path(post_dir).resolve():
        raise FruitSplatError(
            f"{pre_dir} is both the before and the after run; compare two scans of the fruit"
        )
    pre_splat, pre_report = _load_run(pre_dir)
    post_splat, post_report = _load_run(post_dir)
    thresholds = thresholds or _thresholds(pre_report, Path(pre_dir) / "report.json")
    runs = {}
    for label, run_dir, splat, report in (
        ("pre", pre_dir, pre_splat, pre_report),
        ("post", post_dir, post_splat, post_report),
    ):
        metrics = bruise_metrics(splat, thresholds)
        metrics.update(psnr=report.get("psnr"), run_dir=str(run_dir))
        runs[label] = (splat, metrics)
    result = compare_metrics(runs["pre"][1], runs["post"][1])
    out_dir = Path(post_dir if out_dir is None else out_dir)
    _write_text(out_dir / "compare.json", json.dumps(result, indent=1))
    page = _page("FruitSplat: before vs after handling", runs, result["delta"], thresholds)
    _write_text(out_dir / "compare.html", page)
    return result


def write_run_report(out_dir: Path, metrics: dict, extra: dict) -> Path:
    """Write `out_dir`/report.json (`metrics` and `extra` merged) and `out_dir`/index.html.

    The page renders `out_dir`/splat.ply, which the pipeline writes first. Keys in both
    `metrics` and `extra` are refused rather than one silently overwriting the other.
    Returns the path of report.json.
    """
    out_dir = Path(out_dir)
    clash = sorted(set(metrics) & set(extra))
    if clash:
        raise ValueError(f"keys {clash} are in both metrics and extra")
    if not (out_dir / "splat.ply").is_file():
        raise FruitSplatError(f"{out_dir / 'splat.ply'} does not exist; write the splat first")
    report = {**metrics, **extra}
    path = out_dir / "report.json"
    # Page first: a failure to render leaves no report.json that looks like a finished run.
    splat = read_ply(out_dir / "splat.ply")
    page = _page("FruitSplat run", {"run": (splat, report)}, None, _thresholds(report, path))
    _write_text(path, json.dumps(report, indent=1))
    _write_text(out_dir / "index.html", page)
    return path
