"""Where the fingers met the fruit: grasp geometry of placed and knocked-off episodes.

Re-runs the units of a `dexfruit evaluate` folder that hold a failure (evaluations are
deterministic on one machine, so the same episodes come back) and traces every episode:
at the first finger contact, how high the tool centre is above the fruit's widest section,
how far off-centre it is along and across the jaw, how closed the jaw is and how fast it
closes; then how hard the sensors are pressed, how far the wrist sinks while it squeezes and
how far the fruit moves (`COLUMNS`). Prints one line per failed episode and, per size, the
placed episodes' range, so a knock-off's cause reads off the columns.

    python bench/grasp_trace.py runs/eval/sb-dex-1000 [--kinds "knocked off"]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from dexfruit.evaluation.config import EvaluateConfig, RolloutConfig
from dexfruit.evaluation.protocol import plan, unit_rollout
from dexfruit.evaluation.report import read_records
from dexfruit.evaluation.rollout import FAILURES, run_rollouts
from dexfruit.sim.controllers import obs_rotation

COLUMNS = (
    "step",
    "above_mm",
    "along_mm",
    "across_mm",
    "closure",
    "speed",
    "reopen",
    "peak_energy",
    "sink_mm",
    "moved_mm",
    "fell_at",
)
"""step: the first with a finger touching; above: tool centre over the widest section then;
along/across: tool centre from the fruit's axis along and across the jaw; closure: measured
jaw closure (0 open, 1 shut); speed: how much it closed in that step; reopen: the largest
step-to-step drop of the jaw command before it (a new chunk that starts the close over);
peak_energy: the largest tactile energy in the 20 steps from contact; sink: how far the tool
centre went down from contact until the fruit rose 5 mm (lift-off) or fell; moved: how far
the fruit's grasp point had moved in xy when both fingers first pressed; fell_at: the step
its grasp point first sank 5 mm below where it started (-1: never)."""


def trace_episode(steps: list[tuple[dict, np.ndarray, dict]]) -> dict:
    """The COLUMNS of one episode from its (obs, action, info) steps."""
    start = steps[0][2]["grasp_point"]
    touch = next(
        (i for i, (_, _, info) in enumerate(steps) if info["contact_force"].max() > 0), None
    )
    both = next(
        (i for i, (_, _, info) in enumerate(steps) if info["contact_force"].min() > 0),
        len(steps) - 1,
    )
    sank = [i for i, (_, _, info) in enumerate(steps) if info["grasp_point"][2] < start[2] - 0.005]
    row = {"step": -1 if touch is None else touch, "fell_at": sank[0] if sank else -1}
    if touch is None:
        return row | {k: float("nan") for k in COLUMNS if k not in row}
    obs, _, info = steps[touch]
    tcp, point = obs["pose"][:3], info["grasp_point"]
    axis = obs_rotation(obs)[:, 1]  # the jaw's closing direction
    offset = (tcp - point)[:2]
    along = float(offset @ axis[:2])
    across = float(np.linalg.norm(offset - along * axis[:2]))
    moved = np.linalg.norm(steps[both][2]["grasp_point"][:2] - start[:2])
    command = np.array([action[9] for _, action, _ in steps[: touch + 1]])
    energy = max(info["tactile_energy"].max() for _, _, info in steps[touch : touch + 20])
    rose = [i for i, (_, _, info) in enumerate(steps) if info["grasp_point"][2] > start[2] + 0.005]
    end = min([*rose, *sank, len(steps) - 1])
    lowest = min(o["pose"][2] for o, _, _ in steps[touch : max(end, touch) + 1])
    speed = obs["pose"][9] - steps[touch - 1][0]["pose"][9] if touch else 0.0
    return row | {
        "above_mm": 1000 * float(tcp[2] - point[2]),
        "along_mm": 1000 * along,
        "across_mm": 1000 * across,
        "closure": float(obs["pose"][9]),
        "speed": float(speed),
        "reopen": float(max(0.0, -np.diff(command).min())) if len(command) > 1 else 0.0,
        "peak_energy": float(energy),
        "sink_mm": 1000 * float(tcp[2] - lowest),
        "moved_mm": 1000 * float(moved),
    }


def trace_folder(folder: Path, kinds: set[str], every: bool = False) -> list[dict]:
    """Every episode of the units that hold a failure of `kinds`, with its trace."""
    saved = json.loads((folder / "config.json").read_text())
    config = EvaluateConfig(**{**saved, "rollout": RolloutConfig(**saved["rollout"])})
    records = read_records(folder)
    failing = {(r["size"], r["kind"], r["unit_seed"]) for r in records if r["failure"] in kinds}
    rows = []
    for unit in plan(config):
        if unit.key not in failing and not every:
            continue
        rollout = unit_rollout(config.rollout, unit)
        steps: dict[int, list] = {}

        def keep(ep: int, obs: dict, action: np.ndarray, info: dict, steps=steps) -> None:
            # only what the trace reads: the frames of a 25-grasp series would fill memory
            kept = {k: info[k].copy() for k in ("contact_force", "grasp_point", "tactile_energy")}
            steps.setdefault(ep, []).append(({"pose": obs["pose"].copy()}, action.copy(), kept))

        report = run_rollouts(rollout, progress=False, on_step=keep)
        for episode in report["episodes"]:
            outcome = episode["failure"] or "placed"
            trace = trace_episode(steps.pop(episode["episode"]))
            rows.append(
                {
                    "size": unit.size,
                    "kind": unit.kind,
                    "unit_seed": unit.seed,
                    "episode": episode["episode"],
                    "outcome": outcome,
                    **trace,
                }
            )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folder", type=Path, help="a `dexfruit evaluate` folder")
    parser.add_argument(
        "--kinds", nargs="+", default=["knocked off"], choices=FAILURES, help="failures to trace"
    )
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads: 1 reproduces `evaluate --jobs 2` (float sums, so episodes, change)",
    )
    parser.add_argument(
        "--all", action="store_true", help="trace every unit, not only failing ones"
    )
    parser.add_argument("--json", type=Path, help="also write every traced episode here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rows = trace_folder(args.folder, set(args.kinds), args.all)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    header = ("size", "kind", "seed", "ep", "outcome", *COLUMNS)
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for r in rows:
        if r["outcome"] == "placed":
            continue
        cells = (r["size"], r["kind"], r["unit_seed"], r["episode"], r["outcome"])
        print(
            "| "
            + " | ".join(map(str, cells))
            + " | "
            + " | ".join(_fmt(r[k]) for k in COLUMNS)
            + " |"
        )
    for size in dict.fromkeys(r["size"] for r in rows):
        placed = [r for r in rows if r["outcome"] == "placed" and r["size"] == size]
        if not placed:
            continue
        print(f"\n{size}: {len(placed)} placed episodes of the same units, min / median / max")
        for key in COLUMNS[1:-1]:
            values = np.array([r[key] for r in placed], dtype=float)
            low, mid, high = np.nanmin(values), np.nanmedian(values), np.nanmax(values)
            print(f"  {key}: {low:.2f} / {mid:.2f} / {high:.2f}")


def _fmt(value) -> str:
    return str(value) if isinstance(value, int) else f"{value:.2f}"


if __name__ == "__main__":
    main()
