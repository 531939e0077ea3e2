"""Policy inference latency: the naive reference path vs the fast path, in one process.

Builds a randomly initialised paper-profile policy (resnet34 wrist + resnet18 tactile at
224 px, U-Net [256, 512, 1024], 16 DDIM steps) and times `Policy.predict` per action
chunk at batch 1, preprocessing included, both paths alternating on the same inputs and
the same initial noise; then the cpu profile's fast path, one draw and the median of 8
(`--samples 8`). Prints ``key=value`` lines, ``speedup=X.XX`` last. docs/policy.md records
the figures.

    python bench/policy_inference.py [--threads 1] [--repeats 5]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import numpy as np
import torch

from dexfruit.policy import Policy
from dexfruit.policy.config import PolicyConfig, cpu_config, paper_config
from dexfruit.policy.model import DiffusionPolicy
from dexfruit.rotations import POSE_DIM


def observations(size: int, contact: bool, seed: int = 0) -> list[dict[str, np.ndarray]]:
    """Two env-like observation dicts; ``contact`` presses both sensors hard."""
    rng = np.random.default_rng(seed)
    ref = rng.integers(0, 256, (size, size, 3), dtype=np.uint8)
    history = []
    for _ in range(2):
        tactile = ref.copy()
        if contact:
            tactile[: size // 2] = 255 - tactile[: size // 2]
        history.append(
            {
                "wrist_rgb": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
                "tactile_left": tactile,
                "tactile_right": tactile.copy(),
                "tactile_left_ref": ref,
                "tactile_right_ref": ref,
                "pose": rng.uniform(-1, 1, POSE_DIM),
            }
        )
    return history


def build(config: PolicyConfig, fast: bool) -> Policy:
    torch.manual_seed(0)
    return Policy(DiffusionPolicy(config), fast=fast)


def time_ms(
    policy: Policy, history: list[dict[str, np.ndarray]], noise: torch.Tensor | None
) -> float:
    start = time.perf_counter()
    policy.predict_chunk(history, noise)
    return (time.perf_counter() - start) * 1000


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--repeats", type=int, default=5, help="timed chunks per path")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"machine={platform.processor() or platform.machine()} threads={args.threads}")

    config = paper_config()
    naive, fast = build(config, fast=False), build(config, fast=True)
    fast.model.load_state_dict(naive.model.state_dict())
    history = observations(config.image_size, contact=False)
    noise = torch.randn(1, config.horizon, POSE_DIM, generator=torch.Generator().manual_seed(1))
    a, b = naive.predict_chunk(history, noise), fast.predict_chunk(history, noise)  # warm-up
    times: dict[str, list[float]] = {"naive": [], "fast": []}
    for _ in range(args.repeats):
        times["naive"].append(time_ms(naive, history, noise))
        times["fast"].append(time_ms(fast, history, noise))
    naive_ms, fast_ms = (statistics.median(times[k]) for k in ("naive", "fast"))
    print(f"max_abs_action_diff={np.abs(a - b).max():.2e}")

    contact = observations(config.image_size, contact=True)
    fast.predict_chunk(contact, noise)
    contact_ms = statistics.median(time_ms(fast, contact, noise) for _ in range(args.repeats))

    small = build(cpu_config(), fast=True)
    small_history = observations(small.config.image_size, contact=False)
    small_noise = torch.randn(1, small.config.horizon, POSE_DIM)
    small.predict_chunk(small_history, small_noise)
    cpu_ms = statistics.median(
        time_ms(small, small_history, small_noise) for _ in range(args.repeats)
    )
    median8 = Policy(small.model, fast=True, samples=8)
    median8.predict_chunk(small_history)
    median8_ms = statistics.median(
        time_ms(median8, small_history, None) for _ in range(args.repeats)
    )
    print(f"naive_ms={naive_ms:.1f}")
    print(f"fast_ms={fast_ms:.1f}")
    print(f"fast_contact_ms={contact_ms:.1f}  (image gate on: wrist encoder skipped)")
    print(f"cpu_profile_ms={cpu_ms:.1f}")
    print(f"cpu_profile_median_of_8_ms={median8_ms:.1f}  (--samples 8: 8 draws, encoders once)")
    print(f"speedup={naive_ms / fast_ms:.2f}")


if __name__ == "__main__":
    main()
