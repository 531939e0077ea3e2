"""EWA projection of 3D Gaussians to the image, in differentiable torch (3DGS / gsplat maths).

The readable definition: the dense reference uses it, the CPU backend uses it when the
camera itself needs gradients, and cpu.FusedProjection (the same maths in numba, for speed)
is tested against it, as it is against gsplat's own torch reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

NEAR_PLANE = 0.01
"""Gaussians whose centre is nearer than this (camera z) are culled, as gsplat's default."""
EPS2D = 0.3
"""Pixels^2 added to the 2D covariance diagonal (gsplat's eps2d; no antialias compensation)."""
ALPHA_MIN = 1.0 / 255.0
"""Alphas below this are skipped in compositing (3DGS / gsplat)."""
ALPHA_MAX = 0.99
"""Alpha is clamped here so transmittance never reaches zero (3DGS / gsplat)."""
T_MIN = 1e-4
"""Compositing stops before a Gaussian would take transmittance below this (3DGS)."""


@dataclass
class Projection:
    """The projected 2D Gaussians; rows of culled Gaussians hold finite placeholders."""

    means2d: Tensor
    """(N, 2) pixel coordinates of the centres (pixel (x, y) has its centre at x+0.5, y+0.5)."""
    conics: Tensor
    """(N, 3) inverse 2D covariance (a, b, c): sigma = 0.5 (a dx^2 + c dy^2) + b dx dy."""
    depths: Tensor
    """(N,) camera-space z."""
    radii: Tensor
    """(N,) int32 ceil(3 sqrt(largest eigenvalue)) in pixels, 0 where culled."""
    valid: Tensor
    """(N,) bool: in front of the near plane, non-degenerate and overlapping the image."""


def quat_to_rotmat(quats: Tensor) -> Tensor:
    """(N, 3, 3) rotation matrices from (N, 4) wxyz quaternions of any norm."""
    w, x, y, z = torch.nn.functional.normalize(quats, dim=-1).unbind(-1)
    rows = (
        1 - 2 * (y * y + z * z),
        2 * (x * y - w * z),
        2 * (x * z + w * y),
        2 * (x * y + w * z),
        1 - 2 * (x * x + z * z),
        2 * (y * z - w * x),
        2 * (x * z - w * y),
        2 * (y * z + w * x),
        1 - 2 * (x * x + y * y),
    )
    return torch.stack(rows, dim=-1).reshape(-1, 3, 3)


def project(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    viewmat: Tensor,
    K: Tensor,
    width: int,
    height: int,
) -> Projection:
    """Project world-space Gaussians through an OpenCV pinhole camera (EWA splatting).

    The Jacobian uses the camera-space centre clamped to 1.3x the field of view, as gsplat
    does, so that Gaussians far outside the image do not get huge footprints.
    """
    rot_cw, t_cw = viewmat[:3, :3], viewmat[:3, 3]
    p = means @ rot_cw.T + t_cw
    x, y, z = p.unbind(-1)
    in_front = z > NEAR_PLANE
    z = torch.where(in_front, z, torch.ones_like(z))  # finite values (and grads) where culled
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    lim_x_pos = (width - cx) / fx + 0.3 * (0.5 * width / fx)
    lim_x_neg = cx / fx + 0.3 * (0.5 * width / fx)
    lim_y_pos = (height - cy) / fy + 0.3 * (0.5 * height / fy)
    lim_y_neg = cy / fy + 0.3 * (0.5 * height / fy)
    tx = z * torch.minimum(torch.maximum(x / z, -lim_x_neg), lim_x_pos)
    ty = z * torch.minimum(torch.maximum(y / z, -lim_y_neg), lim_y_pos)
    # cov2d = B B^T with B = J W R S (2x3 per Gaussian), written elementwise: batched 3x3
    # matmuls are an order of magnitude slower in torch on CPU at this size.
    jw0 = (fx / z)[:, None] * rot_cw[0] - (fx * tx / (z * z))[:, None] * rot_cw[2]
    jw1 = (fy / z)[:, None] * rot_cw[1] - (fy * ty / (z * z))[:, None] * rot_cw[2]
    rot = quat_to_rotmat(quats)
    b0 = (jw0[:, :, None] * rot).sum(1) * scales
    b1 = (jw1[:, :, None] * rot).sum(1) * scales
    a = (b0 * b0).sum(-1) + EPS2D
    b = (b0 * b1).sum(-1)
    c = (b1 * b1).sum(-1) + EPS2D
    det = a * c - b * b
    ok = in_front & (det > 0)
    det = torch.where(ok, det, torch.ones_like(det))
    conics = torch.stack((c / det, -b / det, a / det), dim=-1)
    means2d = torch.stack((fx * x / z + cx, fy * y / z + cy), dim=-1)

    with torch.no_grad():
        mid = 0.5 * (a + c)
        lam = mid + torch.sqrt(torch.clamp_min(mid * mid - det, 0.1))
        radius = torch.ceil(3.0 * torch.sqrt(lam))
        mx, my = means2d.unbind(-1)
        on_image = (mx + radius > 0) & (mx - radius < width) & (my + radius > 0)
        on_image &= my - radius < height
        valid = ok & on_image & torch.isfinite(radius)
        radii = torch.where(valid, radius, torch.zeros_like(radius)).to(torch.int32)
    return Projection(means2d, conics, p[:, 2], radii, valid)


def depth_order(depths: Tensor, valid: Tensor) -> Tensor:
    """Indices of the valid Gaussians, nearest first (stable, so every backend agrees on ties)."""
    idx = torch.nonzero(valid, as_tuple=True)[0]
    return idx[torch.argsort(depths.detach()[idx], stable=True)]
