"""How fast the per-step fruit geometry work is: the radius lookup a contact query makes and
repainting the damage texture (targets ~2 ms and ~3 ms on one core).

    python bench/fruit_geometry_speed.py

Best of 15 runs each, on a large strawberry: 50 000 directions for the radius lookup, one
damage value per patch for the repaint.
"""

from __future__ import annotations

import time

import numpy as np

from dexfruit.machine import cpu_name
from dexfruit.sim.catalogue import load_catalogue, sample_instance
from dexfruit.sim.fruit_geometry import N_PATCHES, generate_fruit, paint_damage


def best_ms(fn, repeats: int = 15) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1000.0 * min(times)


def main() -> None:
    spec = load_catalogue().fruit("strawberry")
    geometry = generate_fruit(spec, sample_instance(spec, "large", np.random.default_rng(0)))
    directions = np.random.default_rng(0).normal(size=(50_000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    damage = np.random.default_rng(1).uniform(0.0, 1.0, N_PATCHES)
    radius = best_ms(lambda: geometry.radius(directions))
    paint = best_ms(lambda: paint_damage(geometry, damage, spec.bruise_rgb, 1.0))
    print(f"processor: {cpu_name()}")
    print("| what | best of 15 | target |\n|---|---|---|")
    print(f"| radius lookup, 50 000 directions | {radius:.2f} ms | ~2 ms |")
    print(f"| paint damage texture | {paint:.2f} ms | ~3 ms |")


if __name__ == "__main__":
    main()
