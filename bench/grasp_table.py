"""The tactile grasp vs the fixed-width grasp on every fruit and size, as a markdown table.

For each fruit kind and size class: N fresh-fruit episodes (success, drops, hold
force), then the paper's protocol of R regrasps of one fruit (true bruised
surface % and probe stiffness % after the last). Results are the simulator's
measurements; paste the printed table into BENCHMARKS.md.

    python bench/grasp_table.py [--episodes 5] [--regrasps 10] [--seed 0]
    python bench/grasp_table.py --controllers expert --episodes 20   # the demonstrator
"""

from __future__ import annotations

import argparse

import dexfruit  # noqa: F401  (sets MUJOCO_GL before mujoco loads)
from dexfruit.evaluation.rollout import RolloutConfig, run_rollouts
from dexfruit.sim.catalogue import load_catalogue


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--regrasps", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--controllers", default="scripted,scripted-fixed")
    args = parser.parse_args()
    print(
        f"| fruit | size | controller | success ({args.episodes} fruit) | drops | misses "
        f"| hold force N | bruise % per fruit "
        f"| bruise % after {args.regrasps} regrasps | stiffness % after {args.regrasps} |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for kind, spec in load_catalogue().fruits.items():
        for size in spec.sizes:
            for controller in args.controllers.split(","):
                fresh = run_rollouts(
                    RolloutConfig(controller, kind, size, args.episodes, args.seed), progress=False
                )
                same = {"bruise_pct": float("nan"), "stiffness_pct": float("nan")}
                if args.regrasps:
                    same = run_rollouts(
                        RolloutConfig(controller, kind, size, args.regrasps, args.seed, True),
                        progress=False,
                    )
                print(
                    f"| {kind} | {size} | {controller} | {fresh['success_rate']:.0%} "
                    f"| {fresh['drop_rate']:.0%} | {fresh['miss_rate']:.0%} "
                    f"| {fresh['hold_force_n']:.2f} | {fresh['bruise_pct']:.2f} "
                    f"| {same['bruise_pct']:.2f} | {same['stiffness_pct']:.1f} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
