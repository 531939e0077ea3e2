"""Simulator throughput: env steps/s with all three images, and its parts.

Pinned to one CPU core (the issue's target: >= 100 steps/s at 96 px on one core).
Runs the tactile scripted grasp on medium strawberries, so about half the steps
are in contact (the tactile renderer's expensive case). Prints one `key=value`
line per figure; BENCHMARKS.md records them.

    python bench/env_speed.py [--episodes 3]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

import dexfruit  # noqa: F401  (sets MUJOCO_GL before mujoco loads)
from dexfruit.sim.controllers import TactileGrasp
from dexfruit.sim.env import PickPlaceEnv


def measure(size: int, episodes: int) -> dict[str, float]:
    env = PickPlaceEnv(fruit="strawberry", size="medium", image_size=size, tactile_size=size)
    controller = TactileGrasp(env.world.catalogue, env.world.catalogue.fruit("strawberry"))
    steps, step_time, render_time, tactile_time, physics_time = 0, 0.0, 0.0, 0.0, 0.0
    world = env.world
    for ep in range(episodes):
        obs, info = env.reset(seed=ep)
        controller.reset(obs, info)
        done = False
        while not done:
            action = controller.act(obs)
            t0 = time.perf_counter()
            obs, _, terminated, truncated, info = env.step(action)
            step_time += time.perf_counter() - t0
            steps += 1
            done = terminated or truncated
            # The parts, timed again on the same state (not counted in step_time).
            t0 = time.perf_counter()
            world.render("wrist")
            t1 = time.perf_counter()
            world.tactile_frames()
            t2 = time.perf_counter()
            render_time += t1 - t0
            tactile_time += t2 - t1
        # Physics alone: the control step without any sensing.
        t0 = time.perf_counter()
        for _ in range(20):
            world.step(world.data.mocap_pos[world.handles.wrist_mocap].copy(), np.eye(3), 0.0)
        physics_time += (time.perf_counter() - t0) / 20
    env.close()
    return {
        f"env_steps_per_second_{size}": steps / step_time,
        f"wrist_render_ms_{size}": 1e3 * render_time / steps,
        f"tactile_synthesis_ms_per_frame_{size}": 1e3 * tactile_time / steps / 2,
        f"physics_ms_per_control_step_{size}": 1e3 * physics_time / episodes,
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--episodes", type=int, default=3, help="episodes per image size")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    print(f"machine={platform.processor() or platform.machine()} cores_used=1")
    for size in (96, 224):
        for key, value in measure(size, args.episodes).items():
            print(f"{key}={value:.2f}")


if __name__ == "__main__":
    main()
