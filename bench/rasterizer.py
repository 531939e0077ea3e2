"""Rasterizer speed: forward + backward of our numba CPU kernel vs the dense torch reference.

The scene is a trained-splat-like fruit: 20k Gaussians on a bumpy ellipsoid surface that
fills most of a 128x128 view, std devs ~1-2% of the fruit's size, opacities 0.3-0.9, five
channels (RGB + fruit and bruise masks) with geometry_channels=3, as FruitSplat trains.
An iteration is projection + rasterization + an L1 loss + backward. The dense reference
needs pixel chunking (with checkpointing) to fit memory at this size, so it runs fewer
iterations. Prints ``key=value`` lines, ``iterations_per_second`` and ``speedup_vs_dense``
last; docs record the figures.

    python bench/rasterizer.py [--gaussians 20000] [--size 128] [--iterations 50] [--threads 1]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time

import dexfruit.fruitsplat  # noqa: F401  first: it sets OMP_WAIT_POLICY before torch loads

# isort: split
import numba
import torch

from dexfruit.fruitsplat.rasterize import rasterize


def fruit_scene(
    n: int, size: int, seed: int = 0
) -> tuple[list[torch.Tensor], torch.Tensor, torch.Tensor]:
    """Gaussian parameters (leaf tensors needing grad), viewmat and K for a fruit-like splat."""
    g = torch.Generator().manual_seed(seed)
    dirs = torch.nn.functional.normalize(torch.randn(n, 3, generator=g), dim=-1)
    bumps = 1.0 + 0.05 * torch.sin(5 * dirs[:, 0]) * torch.cos(4 * dirs[:, 1])
    means = dirs * torch.tensor([1.0, 0.9, 0.85]) * bumps[:, None]
    quats = torch.randn(n, 4, generator=g)
    scales = torch.exp(torch.empty(n, 3).uniform_(math.log(0.01), math.log(0.03), generator=g))
    opacities = torch.empty(n).uniform_(0.3, 0.9, generator=g)
    colors = torch.rand(n, 5, generator=g)
    f = size / (2 * math.tan(math.radians(50) / 2))
    K = torch.tensor([[f, 0.0, size / 2], [0.0, f, size / 2], [0.0, 0.0, 1.0]])
    viewmat = torch.eye(4)
    viewmat[2, 3] = f / (0.4 * size)  # the fruit's radius of 1 spans 40% of the view
    params = [t.requires_grad_() for t in (means, quats, scales, opacities, colors)]
    return params, viewmat, K


def step(
    params: list[torch.Tensor],
    viewmat: torch.Tensor,
    K: torch.Tensor,
    size: int,
    target: torch.Tensor,
    backend: str,
) -> tuple[float, float]:
    """One training-like iteration; returns its wall and process-CPU seconds (the CPU time
    is the steadier figure on a shared machine when running one thread)."""
    for p in params:
        p.grad = None
    wall, cpu = time.perf_counter(), time.process_time()
    render = rasterize(*params, viewmat, K, size, size, geometry_channels=3, backend=backend)
    render.means2d.retain_grad()
    (render.image - target).abs().mean().backward()
    return time.perf_counter() - wall, time.process_time() - cpu


def median(values: list[float]) -> float:
    return sorted(values)[len(values) // 2]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--gaussians", type=int, default=20_000)
    parser.add_argument("--size", type=int, default=128, help="image width and height, px")
    parser.add_argument("--iterations", type=int, default=50, help="cpu-kernel iterations")
    parser.add_argument("--dense-iterations", type=int, default=1, help="at least 1: slow")
    parser.add_argument(
        "--threads", type=int, default=1, help="torch intra-op threads (numba uses as many)"
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    numba_threads = min(args.threads, numba.config.NUMBA_NUM_THREADS)
    print(f"machine={platform.processor() or platform.machine()} cores={os.cpu_count()}")
    print(f"torch_threads={args.threads} numba_threads={numba_threads}")
    print(f"omp_wait_policy={os.environ.get('OMP_WAIT_POLICY', 'default')}")
    params, viewmat, K = fruit_scene(args.gaussians, args.size)
    target = torch.rand(args.size, args.size, 5, generator=torch.Generator().manual_seed(1))
    print(f"gaussians={args.gaussians} image={args.size}x{args.size} channels=5")

    start = time.perf_counter()
    step(params, viewmat, K, args.size, target, "cpu")  # numba JIT (or cache load)
    print(f"cpu_first_call_s={time.perf_counter() - start:.2f}")
    with torch.no_grad():
        r = rasterize(*params, viewmat, K, args.size, args.size, backend="cpu")
    print(f"visible_gaussians={int((r.radii > 0).sum())} mean_alpha={r.alpha.mean():.3f}")
    cpu = [step(params, viewmat, K, args.size, target, "cpu") for _ in range(args.iterations)]
    cpu_s = median([w for w, _ in cpu])
    print(
        f"cpu_ms_median={cpu_s * 1000:.1f} cpu_ms_min={min(w for w, _ in cpu) * 1000:.1f}"
        f" cpu_process_ms_median={median([c for _, c in cpu]) * 1000:.1f}"
    )
    dense = [
        step(params, viewmat, K, args.size, target, "dense")
        for _ in range(max(1, args.dense_iterations))
    ]
    dense_s = median([w for w, _ in dense])
    print(
        f"dense_s_median={dense_s:.2f} dense_process_s_median={median([c for _, c in dense]):.2f}"
        f" dense_iterations={len(dense)}"
    )
    print(f"dense_iterations_per_second={1 / dense_s:.4f}")
    print(f"iterations_per_second={1 / cpu_s:.2f}")
    print(f"speedup_vs_dense={dense_s / cpu_s:.1f}")


if __name__ == "__main__":
    main()
