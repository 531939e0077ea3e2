"""Pipeline pieces that need no training: the SfM frame turned upright, the hold-out split."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from dexfruit.fruitsplat.cameras import Camera
from dexfruit.fruitsplat.pipeline import holdout_split, upright
from dexfruit.fruitsplat.train import scene_frame


def _orbit(n: int = 24) -> list[Camera]:
    """Cameras circling the origin at radius 2, looking at it, OpenGL axes, world +z up."""
    cams = []
    for i in range(n):
        a = 2 * np.pi * i / n
        eye = np.array([2 * np.cos(a), 2 * np.sin(a), 0.3 * np.sin(2 * a)])
        back = eye / np.linalg.norm(eye)  # OpenGL camera +z points away from the target
        right = np.cross([0.0, 0.0, 1.0], back)
        right /= np.linalg.norm(right)
        c2w = np.eye(4)
        c2w[:3, :3] = np.stack([right, np.cross(back, right), back], axis=1)
        c2w[:3, 3] = eye
        cams.append(Camera(f"f{i}", None, np.eye(3), 8, 8, c2w))  # type: ignore[arg-type]
    return cams


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.1, 10.0))
def test_upright_undoes_any_similarity_of_the_sfm_frame(seed: int, scale: float) -> None:
    transform = np.eye(4)
    transform[:3, :3] = scale * Rotation.random(random_state=seed).as_matrix()
    transform[:3, 3] = np.random.default_rng(seed).normal(size=3) * 5
    moved = [Camera(c.name, c.image_path, c.K, 8, 8, transform @ c.c2w) for c in _orbit()]
    turned, _ = upright(moved)
    centre, _ = scene_frame(turned)
    assert np.allclose(centre, 0.0, atol=1e-6 * scale)
    up = np.mean([c.c2w[:3, 1] for c in turned], axis=0)
    assert np.allclose(up / np.linalg.norm(up), [0.0, 0.0, 1.0], atol=1e-6)


def test_holdout_split_takes_one_in_k() -> None:
    train, held = holdout_split(list(range(20)), 8)
    assert held == [4, 12] and len(train) == 18 and not set(train) & set(held)
    assert holdout_split([1, 2], 0) == ([1, 2], [])
