"""Rotation conventions shared by the simulator, the episode store and the policy.

Pose and action are 10-D: xyz (m), a 6-D rotation, gripper in [0, 1] (0 = open).
The 6-D rotation is the first two *rows* of the rotation matrix, as in the
paper's code (Zhou et al. 2019 use columns; either is continuous). Quaternions
are w-first, as in MuJoCo and the paper's HDF5 recordings.
"""

from __future__ import annotations

import numpy as np

POSE_DIM = 10


def matrix_to_rot6d(matrix: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 6): rows 0 and 1, concatenated."""
    return np.concatenate([matrix[..., 0, :], matrix[..., 1, :]], axis=-1)


def rot6d_to_matrix(rot6d: np.ndarray) -> np.ndarray:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt on the two rows.

    Raises ValueError when the rows are (near) zero or parallel: there is no
    rotation to recover, and guessing one would move the robot somewhere arbitrary.
    """
    rot6d = np.asarray(rot6d, dtype=np.float64)
    a, b = rot6d[..., :3], rot6d[..., 3:6]
    na = np.linalg.norm(a, axis=-1, keepdims=True)
    if np.any(na < 1e-6):
        raise ValueError("6-D rotation has a zero first row; cannot recover a rotation")
    r0 = a / na
    b = b - np.sum(r0 * b, axis=-1, keepdims=True) * r0
    nb = np.linalg.norm(b, axis=-1, keepdims=True)
    if np.any(nb < 1e-6):
        raise ValueError("6-D rotation rows are parallel; cannot recover a rotation")
    r1 = b / nb
    r2 = np.cross(r0, r1)
    return np.stack([r0, r1, r2], axis=-2)


def quat_to_matrix(quat: np.ndarray) -> np.ndarray:
    """(..., 4) w-first quaternions (any norm > 0) -> (..., 3, 3)."""
    q = np.asarray(quat, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )
