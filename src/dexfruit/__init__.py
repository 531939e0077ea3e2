"""DexFruit: gentle robotic handling of fragile fruit, and measuring the damage it does."""

__version__ = "0.1.0"

import os as _os

# Headless offscreen rendering by default (MuJoCo otherwise tries GLFW, which needs a
# display). Must be set before mujoco is first imported; an explicit setting wins.
_os.environ.setdefault("MUJOCO_GL", "egl")
