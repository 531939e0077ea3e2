"""Pictures of the simulated world: the scene, the wrist view and the DenseTact images.

Drives the tactile grasp until both sensors report contact, so the pictures show
the same moment the policy's vision switch acts on.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from dexfruit.sim.controllers import Phase, TactileGrasp
from dexfruit.sim.env import PickPlaceEnv
from dexfruit.tactile import TACTILE_KEYS, tactile_differences


def _labelled_row(images: list[np.ndarray], size: int) -> np.ndarray:
    tiles = [np.asarray(Image.fromarray(im).resize((size, size))) for im in images]
    gap = np.full((size, 4, 3), 255, np.uint8)
    row = [tiles[0]]
    for tile in tiles[1:]:
        row += [gap, tile]
    return np.concatenate(row, axis=1)


def write_snapshots(out: Path, fruit: str = "strawberry", size: str = "medium", seed: int = 0):
    """Write scene.png, wrist.png and tactile.png (before / at contact); returns the paths."""
    env = PickPlaceEnv(fruit=fruit, size=size, image_size=224, tactile_size=224)
    out.mkdir(parents=True, exist_ok=True)
    obs, info = env.reset(seed=seed)
    controller = TactileGrasp(env.world.catalogue, env.world.catalogue.fruit(fruit))
    controller.reset(obs, info)
    before = obs
    while controller.phase is not Phase.SQUEEZE:
        obs, *_ = env.step(controller.act(obs))
        if env.steps > env.max_steps:
            raise RuntimeError("the tactile grasp never reached contact")
    for _ in range(3):  # let the squeeze settle
        obs, *_ = env.step(controller.act(obs))
    paths = {
        "scene.png": env.world.render("overview", (640, 480)),
        "wrist.png": env.world.render("wrist", (320, 320)),
    }
    rows = []
    for frame in (before, obs):
        diffs = [np.repeat(d[..., None], 3, -1) for d in tactile_differences(frame)]
        rows.append(_labelled_row([*(frame[k] for k in TACTILE_KEYS), *diffs], 224))
    gap = np.full((4, rows[0].shape[1], 3), 255, np.uint8)
    paths["tactile.png"] = np.concatenate([rows[0], gap, rows[1]], axis=0)
    env.close()
    written = []
    for name, image in paths.items():
        Image.fromarray(image).save(out / name)
        written.append(out / name)
    return written
