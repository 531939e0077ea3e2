"""The simulated fruit world: MuJoCo scene, fruit damage, DenseTact images, gym env."""

import gymnasium as gym

ENV_ID = "dexfruit/PickPlace-v0"

if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="dexfruit.sim.env:PickPlaceEnv")
