"""Real spherical harmonics up to degree 3, the 3DGS / gsplat colour convention.

Colour = SH(dirs) + 0.5, clamped at 0, so that f_dc = 0 is mid-grey as in 3DGS; a splat
trained here exports to (and renders the same in) any standard 3DGS viewer.
"""

from __future__ import annotations

import torch
from torch import Tensor

_C0 = 0.28209479177387814
_C1 = 0.4886025119029199
_C2 = (
    1.0925484305920792,
    -1.0925484305920792,
    0.31539156525252005,
    -1.0925484305920792,
    0.5462742152960396,
)
_C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)


def spherical_harmonics(degree: int, dirs: Tensor, coeffs: Tensor) -> Tensor:
    """(N, 3) colours from (N, K, 3) SH coefficients seen along (N, 3) view directions.

    ``dirs`` point camera -> Gaussian (normalised here, so any length works). ``degree`` may
    be below the degree ``coeffs`` holds (progressive SH training): only the first
    ``(degree + 1) ** 2`` coefficients are read.
    """
    if not 0 <= degree <= 3:
        raise ValueError(f"SH degree must be 0..3, got {degree}")
    if coeffs.shape[1] < (degree + 1) ** 2:
        raise ValueError(
            f"degree {degree} needs {(degree + 1) ** 2} coefficients, got {coeffs.shape[1]}"
        )
    sh = coeffs
    result = _C0 * sh[:, 0]
    if degree > 0:
        d = torch.nn.functional.normalize(dirs, dim=-1)
        x, y, z = (d[:, i : i + 1] for i in range(3))
        result = result - _C1 * y * sh[:, 1] + _C1 * z * sh[:, 2] - _C1 * x * sh[:, 3]
        if degree > 1:
            xx, yy, zz = x * x, y * y, z * z
            xy, yz, xz = x * y, y * z, x * z
            result = (
                result
                + _C2[0] * xy * sh[:, 4]
                + _C2[1] * yz * sh[:, 5]
                + _C2[2] * (2.0 * zz - xx - yy) * sh[:, 6]
                + _C2[3] * xz * sh[:, 7]
                + _C2[4] * (xx - yy) * sh[:, 8]
            )
            if degree > 2:
                result = (
                    result
                    + _C3[0] * y * (3.0 * xx - yy) * sh[:, 9]
                    + _C3[1] * xy * z * sh[:, 10]
                    + _C3[2] * y * (4.0 * zz - xx - yy) * sh[:, 11]
                    + _C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy) * sh[:, 12]
                    + _C3[4] * x * (4.0 * zz - xx - yy) * sh[:, 13]
                    + _C3[5] * z * (xx - yy) * sh[:, 14]
                    + _C3[6] * x * (xx - 3.0 * yy) * sh[:, 15]
                )
    return torch.clamp_min(result + 0.5, 0.0)
