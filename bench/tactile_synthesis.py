"""Time DenseTact frame synthesis and report the calibration of its contact energy.

Run from the repository root: ``PYTHONPATH=src python bench/tactile_synthesis.py``.
Prints ``key=value`` lines: render times (ms, best of several repeats, one
thread) for an unpressed frame and for a 15 mm sphere pressed 0.15 mm into the
apex, at 96 and 224 px, then the contact energy E of that sphere at several
depths (tau = 500), then the default appearance's statistics at 256 px beside the real
DenseTact 2.0 it is fitted to (`dexfruit.tactile.statistics.REAL_DENSETACT`; the press is
the documented holding press) and the time `dexfruit tactile calibrate` takes to fit the
synthesis to a frame pair at 128 and 256 px.
"""

import os

# The budget is stated for one core; keep BLAS from borrowing the other.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import time  # noqa: E402

import numpy as np  # noqa: E402

from dexfruit.sim.densetact import (  # noqa: E402
    DenseTactConfig,
    DenseTactSensor,
    render,
    sphere_indentation,
)
from dexfruit.sim.tactile_calibration import calibrate, render_pair  # noqa: E402
from dexfruit.tactile import tactile_energy  # noqa: E402
from dexfruit.tactile.statistics import (  # noqa: E402
    REAL_DENSETACT,
    change_statistics,
    frame_statistics,
)

BALL = 0.015
REPEATS = 50


def sphere_press(sensor: DenseTactSensor, depth: float) -> np.ndarray:
    radius = sensor.cfg.dome_radius
    return sphere_indentation(sensor.geometry, np.array([0.0, 0.0, radius + BALL - depth]), BALL)


def best_ms(sensor: DenseTactSensor, indentation: np.ndarray) -> float:
    times = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        render(sensor.background, indentation, sensor.cfg, sensor.rng)
        times.append(time.perf_counter() - start)
    return 1e3 * min(times)


def main() -> None:
    for resolution in (96, 224):
        sensor = DenseTactSensor(DenseTactConfig(resolution=resolution), rng=0)
        pressed = sphere_press(sensor, 0.15e-3)
        unpressed = np.zeros_like(pressed)
        print(f"render_ms_{resolution}_pressed={best_ms(sensor, pressed):.3f}")
        print(f"render_ms_{resolution}_unpressed={best_ms(sensor, unpressed):.3f}")
    for resolution in (96, 224):
        sensor = DenseTactSensor(DenseTactConfig(resolution=resolution), rng=0)
        reference = sensor.reference_frame()
        print(f"energy_{resolution}_none={tactile_energy(sensor.reference_frame(), reference):.0f}")
        for depth_mm in (0.02, 0.05, 0.15, 0.5, 1.5):
            frame = sensor.frame(sphere_press(sensor, depth_mm * 1e-3))
            print(f"energy_{resolution}_{depth_mm}mm={tactile_energy(frame, reference):.0f}")
    reference, pressed = render_pair(DenseTactConfig(resolution=256))
    ours = frame_statistics(reference).as_dict() | change_statistics(pressed, reference).as_dict()
    real = REAL_DENSETACT[0].as_dict() | REAL_DENSETACT[1].as_dict()
    for key, value in ours.items():
        shown = ",".join(f"{v:.1f}" for v in value) if key == "mean_rgb" else f"{value:.3g}"
        theirs = real[key]
        target = ",".join(f"{v:.0f}" for v in theirs) if key == "mean_rgb" else f"{theirs:.3g}"
        print(f"appearance_256_{key}={shown} (real {target})")
    for resolution in (128, 256):
        frames = render_pair(DenseTactConfig(resolution=resolution), seed=1)
        start = time.perf_counter()
        calibrate(*frames)
        print(f"calibrate_s_{resolution}={time.perf_counter() - start:.1f}")


if __name__ == "__main__":
    main()
