"""Does moving the wrist while the jaw squeezes dislodge a fruit? The expert as the test.

Runs the scripted expert on one size class and, only during its close and squeeze phases,
shifts the commanded wrist height: by a constant offset (ramped in over 5 steps) or, with
``--sink-rate``, by a steady sink down to that offset. Prints how many fruit were placed
and how many knocked off. The image-gate switch's failed grasps sank 5-8 mm while squeezing;
this separates "squeezing at the wrong height" from "moving while squeezing".

    python bench/expert_squeeze_disturbance.py --offset-mm -4 --episodes 12
    python bench/expert_squeeze_disturbance.py --offset-mm -8 --sink-rate-mm 0.3
"""

from __future__ import annotations

import argparse

import numpy as np

from dexfruit.sim.controllers import Phase, expert
from dexfruit.sim.env import PickPlaceEnv


def run(
    fruit: str, size: str, seed: int, episodes: int, offset: float, sink_rate: float | None
) -> tuple[int, int]:
    """(placed, knocked off) over `episodes` from `seed`; offset and sink rate in metres."""
    env = PickPlaceEnv(fruit=fruit, size=size, max_steps=200)
    controller = expert(env.world.catalogue, env.world.catalogue.fruit(fruit))
    placed = knocked = 0
    for episode_seed in range(seed, seed + episodes):
        obs, info = env.reset(seed=episode_seed)
        controller.reset(obs, info, np.random.default_rng([episode_seed, 7]))
        squeezing = 0
        while True:
            action = controller.act(obs, 1.0 / env.config.control_hz).copy()
            if controller.phase in (Phase.CLOSE, Phase.SQUEEZE):
                squeezing += 1
                if sink_rate is None:
                    action[2] += offset * min(1.0, squeezing / 5)
                else:  # down at sink_rate per step until the offset
                    action[2] += max(offset, -sink_rate * squeezing)
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        placed += bool(info["is_success"])
        knocked += bool(info["dropped"] and not info["lifted"])
    env.close()
    return placed, knocked


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fruit", default="strawberry")
    parser.add_argument("--size", default="large")
    parser.add_argument("--seed", type=int, default=2400, help="first episode's seed")
    parser.add_argument("--episodes", type=int, default=12)
    parser.add_argument(
        "--offset-mm", type=float, required=True, help="height shift (negative: lower)"
    )
    parser.add_argument(
        "--sink-rate-mm",
        type=float,
        help="sink this far per step (10 Hz) down to --offset-mm instead of a fixed offset",
    )
    args = parser.parse_args()
    rate = None if args.sink_rate_mm is None else args.sink_rate_mm / 1000
    placed, knocked = run(
        args.fruit, args.size, args.seed, args.episodes, args.offset_mm / 1000, rate
    )
    how = f"sinking {args.sink_rate_mm} mm/step to" if rate is not None else "held at"
    print(
        f"{args.fruit}/{args.size}, wrist {how} {args.offset_mm:+} mm while squeezing: "
        f"placed {placed}/{args.episodes}, knocked off {knocked}"
    )


if __name__ == "__main__":
    main()
