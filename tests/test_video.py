"""The one sensor layout of every clip and episode video."""

import numpy as np

from dexfruit.images import resize_square
from dexfruit.tactile import REFERENCE_KEYS, TACTILE_KEYS, tactile_differences
from dexfruit.video import sensor_mosaic


def _frames(steps: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    frames = {"wrist_rgb": rng.integers(0, 256, (steps, 48, 48, 3), dtype=np.uint8)}
    for key, ref in zip(TACTILE_KEYS, REFERENCE_KEYS, strict=True):
        frames[key] = rng.integers(0, 256, (steps, 24, 24, 3), dtype=np.uint8)
        frames[ref] = rng.integers(0, 256, (24, 24, 3), dtype=np.uint8)
    return frames


def test_the_mosaic_puts_each_view_in_its_tile_for_a_step_and_a_stack() -> None:
    frames = _frames(3, np.random.default_rng(0))
    stack = sensor_mosaic(frames, 24)
    assert stack.shape == (3, 48, 72, 3) and stack.dtype == np.uint8
    np.testing.assert_array_equal(stack[:, :24, :24], resize_square(frames["wrist_rgb"], 24))
    for column, (key, diff) in enumerate(
        zip(TACTILE_KEYS, tactile_differences(frames), strict=True), 1
    ):
        tile = np.s_[:, :, 24 * column : 24 * (column + 1)]
        np.testing.assert_array_equal(stack[:, :24][tile], frames[key])
        np.testing.assert_array_equal(stack[:, 24:][tile], np.repeat(diff[..., None], 3, -1))
    assert not stack[:, 24:, :24].any()  # the blank under the wrist view
    one_step = {k: v[1] if k in ("wrist_rgb", *TACTILE_KEYS) else v for k, v in frames.items()}
    np.testing.assert_array_equal(sensor_mosaic(one_step, 24), stack[1])
