"""Policy inference latency: the naive reference path vs the fast path, in one process.

Builds a randomly initialised paper-profile policy (resnet34 wrist + resnet18 tactile at
224 px, U-Net [256, 512, 1024], 16 DDIM steps) and times `Policy.predict` per action
chunk at batch 1, preprocessing included, both paths alternating on the same inputs and
the same initial noise (their actions compared free and in contact); then the cpu
profile's fast path, one draw and the median of 8 (`--samples 8`). Then the fast path's
parts (encoders; one U-Net step with and without MKL-packed weights, interleaved) and this
machine's floor for the paper model: the encoders' FLOPs at the best GEMM rate measured
here plus 16 reads of the U-Net's per-step weights at the measured weight-streaming
bandwidth; a floor above the 250 ms target means no fp32 implementation meets it here.
Prints ``key=value`` lines, ``speedup=X.XX`` last. docs/policy.md records the figures.
``--device cuda`` runs the same on a GPU (rates measured there; the packed-weight
comparison is then addmm against addmm).

    python bench/policy_inference.py [--threads 1] [--repeats 5] [--device cuda]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from dexfruit.machine import cpu_name
from dexfruit.policy import Policy
from dexfruit.policy import model as unet_module
from dexfruit.policy.config import PolicyConfig, cpu_config, paper_config
from dexfruit.policy.model import DiffusionPolicy
from dexfruit.rotations import POSE_DIM

TARGET_MS = 250.0
PACKED_AVAILABLE = unet_module.MKL_PACKED_GEMM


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


def build(config: PolicyConfig, fast: bool, device: torch.device) -> Policy:
    torch.manual_seed(0)
    return Policy(DiffusionPolicy(config), fast=fast, device=device)


def call_ms(fn: Callable[[], object], device: torch.device) -> float:
    """Wall time of ``fn()``, waiting for the GPU's queued work when there is a GPU."""
    start = time.perf_counter()
    fn()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return (time.perf_counter() - start) * 1000


def time_ms(
    policy: Policy, history: list[dict[str, np.ndarray]], noise: torch.Tensor | None
) -> float:
    return call_ms(lambda: policy.predict_chunk(history, noise), policy.device)


def best_ms(fn: Callable[[], object], repeats: int, device: torch.device) -> float:
    fn()
    return min(call_ms(fn, device) for _ in range(repeats))


def machine_rates(device: torch.device) -> tuple[float, float]:
    """(GEMM GFLOP/s, weight-streaming GB/s): a 2048^3 matmul and a GEMV on 256 MB."""
    a, b = torch.randn(2048, 2048, device=device), torch.randn(2048, 2048, device=device)
    gflops = 2 * 2048**3 / best_ms(lambda: a @ b, 5, device) / 1e6
    weights, x = torch.randn(8192, 8192, device=device), torch.randn(8192, device=device)
    gbps = weights.numel() * 4 / best_ms(lambda: torch.mv(weights, x), 5, device) / 1e6
    return gflops, gbps


def parts(policy: Policy, history: list[dict[str, np.ndarray]], repeats: int) -> dict[str, float]:
    """Fast-path encoder and per-step U-Net times (median ms), FLOPs and per-step bytes."""
    model, config, device = policy.model, policy.config, policy.device
    with torch.inference_mode():
        batch = policy.batch(history)
        encode = lambda: model.global_condition(batch, fast=True)  # noqa: E731
        with FlopCounterMode(display=False) as counter:
            cond = encode()
        scheduler = model._inference_scheduler()
        cond_terms = model.unet.film_cond_terms(cond)
        step_terms = model.unet.film_step_terms(scheduler.timesteps.to(device))
        films = [c + s[0] for c, s in zip(cond_terms, step_terms, strict=True)]
        x = torch.randn(1, config.horizon, POSE_DIM, device=device)
        step = lambda: model.unet.forward_film(x, films, fast=True)  # noqa: E731
        step()
        encoder_ms = statistics.median(call_ms(encode, device) for _ in range(repeats))
        step_ms, addmm_ms = [], []  # interleaved: MKL-packed weights vs plain addmm
        for _ in range(4 * repeats):
            step_ms.append(call_ms(step, device))
            unet_module.MKL_PACKED_GEMM = False
            addmm_ms.append(call_ms(step, device))
            unet_module.MKL_PACKED_GEMM = PACKED_AVAILABLE
    per_step = ("step_encoder", "film_step", "film_cond")  # computed once per chunk
    step_bytes = sum(
        p.numel() * p.element_size()
        for name, p in model.unet.named_parameters()
        if not any(part in name for part in per_step)
    )
    return {
        "encoder_ms": encoder_ms,
        "unet_step_ms": statistics.median(step_ms),
        "unet_step_addmm_ms": statistics.median(addmm_ms),
        "encoder_gflop": counter.get_total_flops() / 1e9,
        "unet_step_mb": step_bytes / 1e6,
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--repeats", type=int, default=5, help="timed chunks per path")
    parser.add_argument("--device", default="cpu", help="torch device: cpu, cuda, cuda:1, ...")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    gpu = f" gpu={torch.cuda.get_device_name(device)!r}" if device.type == "cuda" else ""
    print(f"machine={cpu_name()!r} threads={args.threads}{gpu}")

    config = paper_config()
    naive, fast = build(config, False, device), build(config, True, device)
    fast.model.load_state_dict(naive.model.state_dict())
    history = observations(config.image_size, contact=False)
    noise = torch.randn(1, config.horizon, POSE_DIM, generator=torch.Generator().manual_seed(1))
    a, b = naive.predict_chunk(history, noise), fast.predict_chunk(history, noise)  # warm-up
    times: dict[str, list[float]] = {"naive": [], "fast": []}
    for _ in range(args.repeats):
        times["naive"].append(time_ms(naive, history, noise))
        times["fast"].append(time_ms(fast, history, noise))
    naive_ms, fast_ms = (statistics.median(times[k]) for k in ("naive", "fast"))
    contact = observations(config.image_size, contact=True)
    # Both cases are checked: in contact the image gate blanks the wrist, and blank images
    # are where a numerically weaker fast path would show (tests/test_policy.py).
    contact_diff = np.abs(naive.predict_chunk(contact, noise) - fast.predict_chunk(contact, noise))
    print(f"max_abs_action_diff={max(np.abs(a - b).max(), contact_diff.max()):.2e}")
    contact_ms = statistics.median(time_ms(fast, contact, noise) for _ in range(args.repeats))

    small = build(cpu_config(), True, device)
    small_history = observations(small.config.image_size, contact=False)
    small_noise = torch.randn(1, small.config.horizon, POSE_DIM)
    small.predict_chunk(small_history, small_noise)
    cpu_ms = statistics.median(
        time_ms(small, small_history, small_noise) for _ in range(args.repeats)
    )
    median8 = Policy(small.model, fast=True, samples=8, device=device)
    median8.predict_chunk(small_history)
    median8_ms = statistics.median(
        time_ms(median8, small_history, None) for _ in range(args.repeats)
    )
    split = parts(fast, history, args.repeats)
    gflops, gbps = machine_rates(device)
    steps = config.num_inference_steps
    floor_ms = split["encoder_gflop"] / gflops * 1000 + steps * split["unet_step_mb"] / gbps
    print(f"naive_ms={naive_ms:.1f}")
    print(f"fast_ms={fast_ms:.1f}")
    print(f"fast_contact_ms={contact_ms:.1f}  (image gate on: wrist encoder skipped)")
    print(f"cpu_profile_ms={cpu_ms:.1f}")
    print(f"cpu_profile_median_of_8_ms={median8_ms:.1f}  (--samples 8: 8 draws, encoders once)")
    print(
        f"fast_parts: encoders_ms={split['encoder_ms']:.1f} ({split['encoder_gflop']:.1f} GFLOP)"
        f" unet_step_ms={split['unet_step_ms']:.1f} x {steps}"
        f" ({split['unet_step_mb']:.0f} MB of weights per step;"
        f" without MKL-packed weights {split['unet_step_addmm_ms']:.1f})"
    )
    print(f"machine_rates: gemm_gflops={gflops:.0f} weight_stream_gbps={gbps:.1f}")
    print(
        f"floor_ms={floor_ms:.0f}  (encoder FLOPs at the GEMM rate + {steps} U-Net weight reads;"
        f" the {TARGET_MS:.0f} ms target is"
        f" {'above it' if floor_ms <= TARGET_MS else 'below it: out of reach in fp32 here'})"
    )
    print(f"speedup={naive_ms / fast_ms:.2f}")


if __name__ == "__main__":
    main()
