"""DexFruit: gentle robotic handling of fragile fruit, and measuring the damage it does."""

__version__ = "0.1.0"

import os as _os

# Headless offscreen rendering by default (MuJoCo otherwise tries GLFW, which needs a
# display). Must be set before mujoco is first imported; an explicit setting wins.
_os.environ.setdefault("MUJOCO_GL", "egl")
# The tactile renderer's blurs are small matrix products; multi-threaded OpenBLAS makes
# them several times slower on a loaded 2-core machine. Run parallel simulations as
# separate processes instead. Effective only if numpy is not yet imported.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
