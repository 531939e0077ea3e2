"""Controllers and trained policies on every fruit and size, as a markdown table.

For each fruit kind and size class: N fresh-fruit episodes (success, drops, hold
force), then the paper's protocol of R regrasps of one fruit (true bruised surface %
and probe stiffness % after the last, and the share of the R grasps that succeeded).
Rows are scripted controllers (`--controllers`) and trained policies (`--policies
NAME=RUN_DIR`, the paper's Table I when the four variants are given). Results are the simulator's
measurements; paste the printed table into BENCHMARKS.md.

    python bench/grasp_table.py [--episodes 5] [--regrasps 10] [--seed 0]
    python bench/grasp_table.py --controllers expert --episodes 20   # the demonstrator
    python bench/grasp_table.py --fruits strawberry --controllers expert \
        --policies dexfruit=runs/dexfruit-cpu-dart --samples 8 --episodes 24 --regrasps 20

``--jobs N`` runs N rows at a time in separate processes (torch threads shared out among
them); rows print in the same order either way.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

import torch

import dexfruit  # noqa: F401  (sets MUJOCO_GL before mujoco loads)
from dexfruit.evaluation.rollout import RolloutConfig, run_rollouts
from dexfruit.sim.catalogue import load_catalogue


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--episodes", type=int, default=5, help="fresh fruit per row")
    parser.add_argument(
        "--regrasps", type=int, default=10, help="grasps of one fruit (0: skip the protocol)"
    )
    parser.add_argument("--seed", type=int, default=0, help="first episode seed")
    parser.add_argument(
        "--controllers",
        default="scripted,scripted-fixed",
        help="comma list of scripted controllers, '' for none",
    )
    parser.add_argument(
        "--policies", default="", help="comma list of NAME=RUN_DIR (trained policies)"
    )
    parser.add_argument("--samples", type=int, default=1, help="policy chunks per prediction")
    parser.add_argument("--device", default="cpu", help="torch device of the policies")
    parser.add_argument("--fruits", default="all", help="comma list of fruit kinds")
    parser.add_argument("--sizes", default="all", help="comma list of size classes")
    parser.add_argument("--jobs", type=int, default=1, help="rows run at a time (processes)")
    args = parser.parse_args()
    if args.jobs < 1:
        parser.error(f"--jobs must be at least 1, got {args.jobs}")
    rows = [(name, name, None) for name in args.controllers.split(",") if name]
    for item in filter(None, args.policies.split(",")):
        name, sep, path = item.partition("=")
        if not sep:
            parser.error(f"--policies takes NAME=RUN_DIR items, got {item!r}")
        rows.append((name, "scripted", path))
    print(
        f"| fruit | size | controller | success ({args.episodes} fruit) | drops | misses "
        f"| hold force N | bruise % per fruit "
        f"| bruise % after {args.regrasps} regrasps | stiffness % after {args.regrasps} "
        f"| regrasp success | failures (fresh fruit) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    tasks = [
        (kind, size, name, controller, checkpoint, args)
        for kind, spec in load_catalogue().fruits.items()
        if args.fruits == "all" or kind in args.fruits.split(",")
        for size in spec.sizes
        if args.sizes == "all" or size in args.sizes.split(",")
        for name, controller, checkpoint in rows
    ]
    if args.jobs == 1:
        for task in tasks:
            print(table_row(*task), flush=True)
        return
    threads = max(1, (os.cpu_count() or 1) // args.jobs)
    # spawn, not fork: MuJoCo's EGL context and torch's thread pool do not survive a fork.
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(
        args.jobs, context, initializer=torch.set_num_threads, initargs=(threads,)
    ) as pool:
        for future in [pool.submit(table_row, *task) for task in tasks]:
            print(future.result(), flush=True)


def table_row(
    kind: str,
    size: str,
    name: str,
    controller: str,
    checkpoint: str | None,
    args: argparse.Namespace,
) -> str:
    """One markdown row: fresh-fruit episodes, then the regrasp protocol on one fruit."""
    policy = {
        "checkpoint": checkpoint,
        "samples": args.samples if checkpoint else 1,
        "device": args.device,
    }
    base = RolloutConfig(controller, kind, size, args.episodes, args.seed, **policy)
    fresh = run_rollouts(base, progress=False)
    same = {key: float("nan") for key in ("bruise_pct", "stiffness_pct", "success_rate")}
    if args.regrasps:
        same = run_rollouts(replace(base, episodes=args.regrasps, same_fruit=True), progress=False)
    wins = round(fresh["success_rate"] * args.episodes)
    failures = ", ".join(f"{n} {k}" for k, n in fresh["failures"].items() if n) or "-"
    return (
        f"| {kind} | {size} | {name} | {wins}/{args.episodes} ({fresh['success_rate']:.0%}) "
        f"| {fresh['drop_rate']:.0%} | {fresh['miss_rate']:.0%} "
        f"| {fresh['hold_force_n']:.2f} | {fresh['bruise_pct']:.2f} "
        f"| {same['bruise_pct']:.2f} | {same['stiffness_pct']:.1f} "
        f"| {same['success_rate']:.0%} | {failures} |"
    )


if __name__ == "__main__":
    main()
