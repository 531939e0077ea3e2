"""The simulated fruit world: MuJoCo scene, fruit damage, DenseTact images, gym env."""

import contextlib

import gymnasium as gym

# MuJoCo's offscreen renderer runs on Mesa (llvmpipe), and triton, which torch imports
# lazily (its optimisers, torch.compile), bundles another LLVM: importing triton after a
# Mesa GL context exists segfaults the process. Importing it first is safe (~0.3 s), so
# do it before any renderer is made; one process can then render and train.
with contextlib.suppress(ImportError):
    import triton  # noqa: F401

ENV_ID = "dexfruit/PickPlace-v0"

if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="dexfruit.sim.env:PickPlaceEnv")
