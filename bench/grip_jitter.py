"""Does the expert's grip survive a jittery jaw command, as a learned policy's is?

The scripted expert picks and places strawberries while white noise is added to the jaw
command it *executes* (its own state never sees the noise), for each ``--jaw-noise`` level
(closure std; 0.01 = 0.42 mm per finger): successes and drops out of ``--episodes`` fresh
strawberries, sizes in turn, on seeds 7100+ (no demo or evaluation seed). A learned policy's
jaw error is 0.04-0.05 RMS (docs/policy.md), so a grip that only survives far less cannot be
imitated, however good the policy.

    python bench/grip_jitter.py [--jaw-noise 0 0.002 0.005 0.01 0.02] [--safety-factor 3]
    python bench/grip_jitter.py --catalogue my_fruits.toml   # e.g. another jaw servo
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

from dataclasses import replace  # noqa: E402

import numpy as np  # noqa: E402

from dexfruit.sim.controllers import GraspConfig, expert  # noqa: E402
from dexfruit.sim.env import PickPlaceEnv  # noqa: E402

SIZES = ("small", "medium", "large")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument(
        "--jaw-noise", type=float, nargs="+", default=[0.0, 0.002, 0.005, 0.01, 0.02]
    )
    parser.add_argument("--wrist-noise", type=float, default=0.0, help="per-axis std (m)")
    parser.add_argument("--episodes", type=int, default=9, help="fresh strawberries per level")
    parser.add_argument(
        "--safety-factor", type=float, default=GraspConfig.safety_factor, help="the expert's hold"
    )
    parser.add_argument("--catalogue", help="fruit catalogue file (default: the bundled one)")
    parser.add_argument("--noslip", type=int, default=0, help="MuJoCo noslip_iterations")
    args = parser.parse_args()
    env = PickPlaceEnv(fruit="strawberry", catalogue_path=args.catalogue)
    catalogue = env.world.catalogue
    print("| executed jaw noise | success | dropped | bruise % (mean) |\n|---|---|---|---|")
    for jaw in args.jaw_noise:
        grasp = expert(catalogue, catalogue.fruit("strawberry"))
        grasp.base_config = replace(grasp.base_config, safety_factor=args.safety_factor)
        rng = np.random.default_rng(0)
        wins = drops = 0
        bruise = []
        for episode in range(args.episodes):
            obs, info = env.reset(seed=7100 + episode, options={"size": SIZES[episode % 3]})
            env.world.model.opt.noslip_iterations = args.noslip
            grasp.reset(obs, info, np.random.default_rng(episode))
            while True:
                action = grasp.act(obs).copy()
                action[:3] += rng.normal(0.0, args.wrist_noise, 3) if args.wrist_noise else 0.0
                action[9] = np.clip(action[9] + rng.normal(0.0, jaw), 0.0, 1.0)
                obs, _, terminated, truncated, info = env.step(action)
                if terminated or truncated:
                    break
            wins += bool(info["is_success"])
            drops += bool(info["dropped"])
            bruise.append(info["bruise_fraction"])
        print(
            f"| {jaw} | {wins}/{args.episodes} | {drops} | {100 * np.mean(bruise):.2f} |",
            flush=True,
        )
    env.close()


if __name__ == "__main__":
    main()
