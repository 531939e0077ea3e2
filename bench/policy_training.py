"""Training-step throughput of a policy profile: frames read per window vs cached in RAM.

Run from the repository root:
``python bench/policy_training.py --data data/strawberry-mixed.zarr`` (any episode store;
``dexfruit collect`` makes one). Times whole optimiser steps (load the batch, forward,
backward, AdamW, EMA) of the cpu profile's `dexfruit` policy on the store's training
windows, in one process, alternating blocks of steps between:

- ``read``: every window's frames decoded from the store and preprocessed again
  (``frame_cache_mb=0``), AdamW updating one tensor at a time (the old loop);
- ``cached``: `PolicyDataset`'s preprocessed frames in RAM and fused AdamW (the present
  `dexfruit train`).

Prints ``key=value`` lines; the last is ``speedup=X.XX`` (read / cached ms per step).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from torch.utils.data import DataLoader

from dexfruit.policy.config import make_config
from dexfruit.policy.dataset import PolicyDataset, training_lowdim
from dexfruit.policy.model import DiffusionPolicy
from dexfruit.policy.preprocess import collate
from dexfruit.policy.train import EMA


def make_setup(data: str, profile: str, cache: bool) -> tuple:
    config = make_config(profile, variant="dexfruit", frame_cache_mb=4096 if cache else 0)
    dataset = PolicyDataset(data, config, "train")
    torch.manual_seed(0)
    model = DiffusionPolicy(config).train()
    lowdim = training_lowdim(data, config)
    model.pose_normalizer.fit(lowdim["pose"])
    model.action_normalizer.fit(lowdim["action"])
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr, fused=cache)
    loader = DataLoader(
        dataset, batch_size=config.batch_size, shuffle=True, collate_fn=collate, drop_last=True
    )
    return model, optimizer, EMA(model, config), loader, dataset.cached


def time_steps(setup: tuple, steps: int) -> float:
    """Milliseconds per optimiser step over ``steps`` steps, batch loading included."""
    model, optimizer, ema, loader, _ = setup
    batches = iter(loader)
    start = time.perf_counter()
    for _ in range(steps):
        loss, _ = model(next(batches))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        ema.update(model)
    return 1e3 * (time.perf_counter() - start) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="episode store (.zarr)")
    parser.add_argument("--profile", default="cpu", choices=("cpu", "paper"))
    parser.add_argument("--steps", type=int, default=20, help="steps per timed block")
    parser.add_argument("--rounds", type=int, default=3, help="blocks per variant")
    parser.add_argument("--threads", type=int, help="torch threads (default: torch's)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    start = time.perf_counter()
    cached = make_setup(args.data, args.profile, cache=True)
    print(f"cache_build_s={time.perf_counter() - start:.1f} cached={cached[4]}")
    read = make_setup(args.data, args.profile, cache=False)
    for setup in (read, cached):
        time_steps(setup, 3)  # warm-up: allocator, oneDNN kernels
    times: dict[str, list[float]] = {"read": [], "cached": []}
    for _ in range(args.rounds):
        times["read"].append(time_steps(read, args.steps))
        times["cached"].append(time_steps(cached, args.steps))
    medians = {name: statistics.median(values) for name, values in times.items()}
    print(f"threads={torch.get_num_threads()} batch={cached[0].config.batch_size}")
    for name, values in times.items():
        blocks = ", ".join(f"{v:.0f}" for v in values)
        print(f"{name}_ms_per_step={medians[name]:.1f} (blocks: {blocks})")
    print(f"speedup={medians['read'] / medians['cached']:.2f}")


if __name__ == "__main__":
    main()
