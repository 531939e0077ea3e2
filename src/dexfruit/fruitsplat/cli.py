"""The `fruitsplat` command: a fruit video in, a bruise-labelled 3D Gaussian splat out."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from dexfruit import __version__
from dexfruit.console import run_command
from dexfruit.fruitsplat.errors import FruitSplatError


def _run(args: argparse.Namespace) -> int:
    from dexfruit.fruitsplat.analysis import BruiseThresholds
    from dexfruit.fruitsplat.pipeline import RunConfig, quick_run_config, run

    config = quick_run_config() if args.quick else RunConfig()
    train = config.train
    if args.steps is not None:
        train = replace(train, steps=args.steps)
    if args.device is not None:
        train = replace(train, device=args.device)
    if args.full_scene:
        train = replace(train, object_only=False)
    config = replace(
        config,
        n_frames=args.frames,
        max_size=args.max_size if args.max_size is not None else config.max_size,
        poses=str(args.poses) if args.poses else None,
        fruit_masks=args.fruit_masks,
        bruise_masks=args.bruise_masks,
        train=train,
        thresholds=BruiseThresholds(fruit=args.fruit_threshold, bruise=args.bruise_threshold),
    )
    report = run(
        args.input, args.out, config, progress=not args.no_progress, overwrite=args.overwrite
    )
    keys = ("bruise_pct", "bruise_pct_area", "n_gaussians", "psnr")
    if args.json:
        print(json.dumps({k: report[k] for k in keys} | {"out": str(args.out)}, indent=2))
    else:
        print(
            f"bruised: {report['bruise_pct']:.2f}% of fruit Gaussians, "
            f"{report['bruise_pct_area']:.2f}% of fruit surface (area-weighted); "
            f"{report['n_gaussians']} Gaussians, held-out PSNR {report['psnr']:.2f} dB\n"
            f"splat: {args.out / 'splat.ply'}   report: {args.out / 'index.html'}"
        )
    return 0


def _compare(args: argparse.Namespace) -> int:
    from dexfruit.fruitsplat.report import compare_runs

    result = compare_runs(args.pre, args.post, args.out)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for key in ("bruise_pct", "bruise_pct_area"):
            print(
                f"{key}: pre {result['pre'][key]:.2f}  post {result['post'][key]:.2f}  "
                f"delta {result['delta'][key]:+.2f}"
            )
        print(f"report: {(args.out or args.post) / 'compare.html'}")
    return 0


def _train_bruise_model(args: argparse.Namespace) -> int:
    from dexfruit.fruitsplat.bruise_model import train_bruise_model

    best = train_bruise_model(
        args.dataset, args.out, args.epochs, args.imgsz, args.model, args.batch, args.device
    )
    print(f"bruise model: {best}  (use: fruitsplat run VIDEO --bruise-masks yolo:{best})")
    return 0


def _train_bruise_unet(args: argparse.Namespace) -> int:
    from dexfruit.fruitsplat.bruise_unet import UnetConfig, train_bruise_unet

    config = UnetConfig(steps=args.steps, lr=args.lr, val_share=args.val_share, seed=args.seed)
    record = train_bruise_unet(
        args.scans,
        args.out,
        config,
        args.device,
        not args.no_progress,
        args.init_from,
        overwrite=args.overwrite,
    )
    val = record["val_iou"]
    print(
        f"bruise U-Net in {args.out}: loss {record['loss_first']:.3f} -> "
        f"{record['loss_last']:.3f}, held-out IoU "
        + (f"{val:.3f} on {', '.join(record['val_scans'])}" if val is not None else "not measured")
    )
    print(f"use: fruitsplat run VIDEO --bruise-masks unet:{args.out}")
    return 0


def _export_bruise_dataset(args: argparse.Namespace) -> int:
    from dexfruit.fruitsplat.bruise_model import export_yolo_dataset

    print(export_yolo_dataset(args.scans, args.out, args.val_share, args.overwrite))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fruitsplat",
        description=(
            "FruitSplat: reconstruct a fruit as a 3D Gaussian splat from a video, with a "
            "fruit and a bruise probability per Gaussian, and measure its bruised share "
            "(before vs after handling). Runs on CPU; uses gsplat on CUDA."
        ),
    )
    parser.add_argument("--version", action="version", version=f"fruitsplat {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = sub.add_parser(
        "run",
        help="video or frames -> splat.ply + report.json",
        description=(
            "Sample sharp frames, estimate camera poses with pycolmap (or use --poses), "
            "segment fruit and bruises in 2D, fit the splat, export DIR/splat.ply and "
            "DIR/report.json (bruise_pct, bruise_pct_area, n_gaussians, psnr) and "
            "DIR/index.html."
        ),
    )
    run.add_argument("input", type=Path, help="a video (mp4/mov/avi/mkv) or a folder of frames")
    run.add_argument("--out", type=Path, required=True, help="run folder")
    run.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the results of an earlier run in --out (kept if this run fails)",
    )
    run.add_argument("--poses", type=Path, help="known poses (nerfstudio transforms.json)")
    run.add_argument("--steps", type=int, help="training steps (default 10000; --quick 2000)")
    run.add_argument("--quick", action="store_true", help="the CPU setting: 160 px, 2000 steps")
    run.add_argument(
        "--frames",
        type=int,
        default=60,
        help="frames to use, evenly spread (default 60; with --poses, of those it lists)",
    )
    run.add_argument("--max-size", type=int, help="downscale frames to this longer side (px)")
    run.add_argument(
        "--fruit-masks",
        default="colour",
        help="fruit masks: colour (built in) or sam2:CHECKPOINT[:CONFIG] (default colour)",
    )
    run.add_argument(
        "--bruise-masks",
        default="colour",
        help=(
            "bruise masks: colour (built in, discolouration), unet:FOLDER "
            "(train-bruise-unet) or yolo:WEIGHTS.pt (default colour)"
        ),
    )
    run.add_argument("--fruit-threshold", type=float, default=0.5, help="P(fruit) to keep")
    run.add_argument(
        "--bruise-threshold", type=float, default=0.3, help="P(bruise) counted as bruised"
    )
    run.add_argument(
        "--full-scene", action="store_true", help="reconstruct the background too (as the paper)"
    )
    run.add_argument("--device", help="cpu or cuda (default cpu)")
    run.add_argument("--json", action="store_true", help="print the report's key numbers as JSON")
    run.add_argument("--no-progress", action="store_true")
    run.set_defaults(func=_run)

    compare = sub.add_parser(
        "compare",
        help="bruise %% before vs after handling",
        description="Compare two run folders; writes compare.json and compare.html.",
    )
    compare.add_argument("pre", type=Path, help="run folder of the fruit before handling")
    compare.add_argument("post", type=Path, help="run folder of the fruit after handling")
    compare.add_argument("--out", type=Path, help="report folder (default: POST)")
    compare.add_argument("--json", action="store_true", help="print pre, post, delta as JSON")
    compare.set_defaults(func=_compare)

    trainer = sub.add_parser(
        "train-bruise-model",
        help="train a YOLO segmentation bruise model on your labelled images",
        description=(
            "Train an ultralytics YOLO segmentation model from scratch (offline) on a "
            "dataset in ultralytics format; prints the weights path for --bruise-masks."
        ),
    )
    trainer.add_argument("dataset", type=Path, help="ultralytics dataset YAML")
    trainer.add_argument("--out", type=Path, required=True)
    trainer.add_argument("--epochs", type=int, default=50)
    trainer.add_argument("--imgsz", type=int, default=640)
    trainer.add_argument("--model", default="yolo11n-seg.yaml", help="architecture YAML")
    trainer.add_argument("--batch", type=int, default=16)
    trainer.add_argument("--device", help="cpu, 0, 0,1 ... (default: ultralytics' choice)")
    trainer.set_defaults(func=_train_bruise_model)

    unet = sub.add_parser(
        "train-bruise-unet",
        help="train a U-Net bruise segmenter on labelled scans (minutes on a CPU)",
        description=(
            "Train a per-pixel U-Net (segmentation_models_pytorch, from scratch) on folders "
            "with images/frame_N.png and masks/bruise_N.png (255 = bruise; `dexfruit scan` "
            "writes them), optionally masks/fruit_N.png. Whole scans are held out to "
            "measure IoU. Use the folder with --bruise-masks unet:FOLDER."
        ),
    )
    unet.add_argument("scans", type=Path, nargs="+", help="labelled scan folders")
    unet.add_argument("--out", type=Path, required=True, help="model folder")
    unet.add_argument("--steps", type=int, default=800, help="training steps (default 800)")
    unet.add_argument(
        "--lr", type=float, default=2e-3, help="peak learning rate, one-cycle (default 2e-3)"
    )
    unet.add_argument(
        "--init-from",
        type=Path,
        help="fine-tune this train-bruise-unet folder instead of starting from random weights "
        "(a lower --lr, e.g. 5e-4, suits fine-tuning)",
    )
    unet.add_argument(
        "--val-share", type=float, default=0.15, help="share of scans held out (default 0.15)"
    )
    unet.add_argument("--seed", type=int, default=0)
    unet.add_argument("--overwrite", action="store_true", help="replace a U-Net already in --out")
    unet.add_argument("--device", help="cpu or cuda (default: cuda if available)")
    unet.add_argument("--no-progress", action="store_true")
    unet.set_defaults(func=_train_bruise_unet)

    export = sub.add_parser(
        "export-bruise-dataset",
        help="turn scans with bruise masks into a YOLO segmentation dataset",
        description="Folders with images/ and masks/bruise_*.png (e.g. `dexfruit scan`).",
    )
    export.add_argument("scans", type=Path, nargs="+")
    export.add_argument("--out", type=Path, required=True)
    export.add_argument("--val-share", type=float, default=0.2)
    export.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an earlier dataset in --out (kept if this export fails)",
    )
    export.set_defaults(func=_export_bruise_dataset)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_command(args.func, args, "fruitsplat", expected=(FruitSplatError,))


if __name__ == "__main__":
    sys.exit(main())
