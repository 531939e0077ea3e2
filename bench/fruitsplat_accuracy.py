"""FruitSplat accuracy on simulated turntable scans with ground truth.

For a fresh and a damaged fruit (`dexfruit scan`, the damaged one over-squeezed
`--grasps` times), runs `fruitsplat run` on the scan's frames with known poses and with
pycolmap poses, then scores the held-out frames against the simulator's ground truth:
PSNR, rendered fruit and bruise mask IoU, and both bruise % metrics against the true
bruised surface %. Prints one line per run and writes OUT/accuracy.json.

    python bench/fruitsplat_accuracy.py --out outputs/fruitsplat-accuracy \
        [--bruise-masks unet:runs/bruise-unet] [--resume]

With --resume, a run whose folder already holds a report made with the same settings is
scored again but not retrained, so an interrupted benchmark loses only its unfinished run.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from PIL import Image

from dexfruit.fruitsplat.cameras import read_transforms
from dexfruit.fruitsplat.evaluate import evaluate_views
from dexfruit.fruitsplat.frames import load_image
from dexfruit.fruitsplat.pipeline import RunConfig, holdout_split, quick_run_config, run
from dexfruit.fruitsplat.ply import read_ply
from dexfruit.sim.config import ScanConfig
from dexfruit.sim.scan import scan_fruit


def _mask(path: Path, size: tuple[int, int]) -> np.ndarray:
    image = Image.open(path).convert("L").resize(size, Image.Resampling.NEAREST)
    return np.asarray(image, dtype=np.float32) / 255.0


def ground_truth_scores(scan: Path, run_dir: Path, config: RunConfig) -> dict:
    """Held-out views of the run, rendered and scored against the scan's true masks."""
    truth = json.loads((scan / "ground_truth.json").read_text())
    masks = {Path(f["file_path"]).stem: f for f in truth["frames"]}
    cameras = read_transforms(run_dir / "transforms.json")
    _, held = holdout_split(cameras, config.holdout_every)
    report = json.loads((run_dir / "report.json").read_text())
    scores = evaluate_views(
        read_ply(run_dir / "splat.ply"),
        held,
        [load_image(c.image_path) for c in held],
        [_mask(scan / masks[c.name]["fruit_mask_path"], (c.width, c.height)) for c in held],
        [_mask(scan / masks[c.name]["bruise_mask_path"], (c.width, c.height)) for c in held],
        background=tuple(report["background"]),
        backend=config.train.backend,
    )
    true_pct = truth["bruised_surface_pct"]
    return {
        "psnr": scores["psnr"],
        "fruit_iou": scores["fruit_iou"],
        "bruise_iou": scores["bruise_iou"],
        "true_bruise_pct": true_pct,
        "bruise_pct": report["bruise_pct"],
        "bruise_pct_area": report["bruise_pct_area"],
        "error_pct": report["bruise_pct"] - true_pct,
        "error_pct_area": report["bruise_pct_area"] - true_pct,
        "n_gaussians": report["n_gaussians"],
        "n_held_out": len(held),
        "registered": report.get("registered"),
    }


def finished_run(run_dir: Path, config: RunConfig) -> dict | None:
    """The report of a finished run made with exactly `config`, else None."""
    report, saved = run_dir / "report.json", run_dir / "config.json"
    if not (report.exists() and saved.exists()):
        return None
    same = json.loads(saved.read_text()) == json.loads(json.dumps(config.to_dict()))
    return json.loads(report.read_text()) if same else None


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument(
        "--out", type=Path, default=Path("outputs/fruitsplat-accuracy"), help="results folder"
    )
    parser.add_argument("--fruit", default="strawberry", help="fruit kind to scan")
    parser.add_argument("--size", default="large", help="size class of the fruit")
    parser.add_argument("--seed", type=int, default=3, help="which fruit of that size")
    parser.add_argument("--grasps", type=int, default=6, help="damaging grasps (damaged fruit)")
    parser.add_argument("--frames", type=int, default=60, help="turntable frames per scan")
    parser.add_argument("--image-size", type=int, default=160, help="frame width and height, px")
    parser.add_argument("--steps", type=int, help="training steps (default: the quick setting)")
    parser.add_argument("--poses", default="known,sfm", help="comma list of known, sfm")
    parser.add_argument(
        "--conditions", default="fresh,damaged", help="comma list of fresh, damaged"
    )
    parser.add_argument(
        "--bruise-masks", default="colour", help="bruise masker spec, as `fruitsplat run`'s"
    )
    parser.add_argument(
        "--resume", action="store_true", help="keep finished runs made with the same settings"
    )
    args = parser.parse_args()

    config = quick_run_config(n_frames=args.frames, blur_drop=0.0)
    config = replace(config, bruise_masks=args.bruise_masks)
    if args.steps:
        config = replace(config, train=replace(config.train, steps=args.steps))
    print(
        f"machine={platform.processor() or platform.machine()} python={platform.python_version()}"
        f" bruise_masks={args.bruise_masks}"
    )
    results = []
    for condition in args.conditions.split(","):
        scan = args.out / "scans" / condition
        grasps = args.grasps if condition == "damaged" else 0
        if not (scan / "ground_truth.json").exists():
            scan_config = ScanConfig(frames=args.frames, image_size=args.image_size)
            scan_fruit(args.fruit, args.size, args.seed, scan, grasps, scan_config, False)
        for poses in args.poses.split(","):
            run_dir = args.out / f"{condition}-{poses}"
            known = str(scan / "transforms.json") if poses == "known" else None
            run_config = replace(config, poses=known)
            done = finished_run(run_dir, run_config) if args.resume else None
            if done is None:
                started = time.perf_counter()
                run(scan / "images", run_dir, run_config, progress=False, overwrite=True)
                seconds = time.perf_counter() - started
            else:
                seconds = sum(done["timings_s"].values())
                print(f"{condition:8s} {poses:6s} kept the finished run in {run_dir}")
            scores = {"condition": condition, "poses": poses, "seconds": round(seconds, 1)}
            scores |= ground_truth_scores(scan, run_dir, config)
            results.append(scores)
            print(
                f"{condition:8s} {poses:6s} psnr={scores['psnr']:.2f} "
                f"fruit_iou={scores['fruit_iou']:.3f} bruise_iou={scores['bruise_iou']:.3f} "
                f"true={scores['true_bruise_pct']:.2f}% count={scores['bruise_pct']:.2f}% "
                f"area={scores['bruise_pct_area']:.2f}% n={scores['n_gaussians']} "
                f"time={seconds:.0f}s",
                flush=True,
            )
    (args.out / "accuracy.json").write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
