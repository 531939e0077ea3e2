"""DexFruit: gentle robotic handling of fragile fruit, and measuring the damage it does."""

__version__ = "0.1.0"

import os as _os
import sys as _sys

# Headless offscreen rendering by default (MuJoCo otherwise tries GLFW, which needs a
# display). Must be set before mujoco is first imported; an explicit setting wins.
_os.environ.setdefault("MUJOCO_GL", "egl")
# The tactile renderer's blurs are small matrix products; multi-threaded OpenBLAS makes
# them several times slower on a loaded 2-core machine. Run parallel simulations as
# separate processes instead. Effective only if numpy is not yet imported.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def use_passive_openmp_waiting() -> None:
    """Make torch's OpenMP workers sleep between parallel ops instead of busy-waiting.

    libgomp's default spin keeps both cores of a small machine busy after every torch op,
    starving whatever runs next in other threads or processes: the numba rasterizer
    (bench/rasterizer.py 19.2 -> 25.8 it/s) and DataLoader workers (a cpu-profile epoch
    with one worker 91-95 s -> 84-85 s). Single-process work with many small torch ops is
    slower with it (inference ~15 %; a cpu-profile training step 253-298 vs 444-506 ms), so
    commands opt in. libgomp reads OMP_WAIT_POLICY once, when torch loads: call this
    before torch is imported. An explicit setting wins.
    """
    if "torch" not in _sys.modules:
        _os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
