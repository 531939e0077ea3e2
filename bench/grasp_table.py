"""Controllers and trained policies on every fruit and size, as a markdown table.

Runs the protocol of `dexfruit evaluate` (`dexfruit.evaluation.protocol`) for every fruit
kind and method, and prints one row per size class: fresh-fruit success with its 95 %
interval and failures, hold force and bruise after one grasp, then success, bruise % and
stiffness % over the regrasps of one fruit. Rows are scripted controllers (`--controllers`)
and trained policies (`--policies NAME=RUN_DIR`: the paper's Table I when the four variants
are given). Each evaluation keeps its records in OUT/<fruit>-<name>, so re-running the same
command resumes and an evaluation can go into `dexfruit report` as it is.

    python bench/grasp_table.py --out runs/table --fresh 5 --trials 10 --seed 0
    python bench/grasp_table.py --out runs/eval-1000 --fruits strawberry --controllers expert \\
        --policies dexfruit=models/strawberry/dexfruit --fresh 24 --trials 0 --seed 1000 --jobs 2
"""

from __future__ import annotations

import argparse
from pathlib import Path

import dexfruit  # noqa: F401  (sets MUJOCO_GL before mujoco loads)
from dexfruit.evaluation.config import EvaluateConfig, RolloutConfig
from dexfruit.evaluation.protocol import evaluate, format_failures, format_rate
from dexfruit.sim.catalogue import load_catalogue


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--out", required=True, help="folder for one evaluation per row group")
    parser.add_argument("--fresh", type=int, default=5, help="fresh fruit per size class")
    parser.add_argument(
        "--trials", type=int, default=10, help="grasps of one fruit per size (0: none)"
    )
    parser.add_argument("--seed", type=int, default=0, help="first trial seed")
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
    parser.add_argument("--jobs", type=int, default=1, help="trials run at a time (processes)")
    args = parser.parse_args()
    methods = [(name, {"controller": name}) for name in args.controllers.split(",") if name]
    for item in filter(None, args.policies.split(",")):
        name, sep, path = item.partition("=")
        if not sep:
            parser.error(f"--policies takes NAME=RUN_DIR items, got {item!r}")
        methods.append((name, {"checkpoint": path, "samples": args.samples, "device": args.device}))
    print(
        f"| fruit | size | method | success ({args.fresh} fresh fruit) | failures "
        f"| hold force N | bruise % one grasp | success of {args.trials} regrasps "
        f"| bruise % after | stiffness % after |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    catalogue = load_catalogue()
    for kind, spec in catalogue.fruits.items():
        if args.fruits != "all" and kind not in args.fruits.split(","):
            continue
        sizes = [s for s in spec.sizes if args.sizes == "all" or s in args.sizes.split(",")]
        for name, method in methods:
            config = EvaluateConfig(
                rollout=RolloutConfig(fruit=kind, seed=args.seed, **method),
                sizes=tuple(sizes),
                fresh=args.fresh,
                trials=args.trials,
            )
            summary = evaluate(config, Path(args.out) / f"{kind}-{name}", jobs=args.jobs)
            for size, entry in summary["sizes"].items():
                print(f"| {kind} | {size} | {name} | {_row(entry)} |", flush=True)


def _row(entry: dict) -> str:
    fresh, regrasp = entry["fresh"], entry.get("regrasp")
    cells = [format_rate(fresh)]
    cells.append(format_failures(entry["failures"]))
    cells += [_number(entry["hold_force_n"], 2), _number(entry["bruise_pct_one_grasp"], 2)]
    if regrasp:
        cells += [format_rate(regrasp), _number(regrasp["bruise_pct"], 2)]
        cells.append(_number(regrasp["stiffness_pct"], 1))
    else:
        cells += ["-", "-", "-"]
    return " | ".join(cells)


def _number(value: float | None, digits: int) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


if __name__ == "__main__":
    main()
