"""The fast CPU path: a tile-based Gaussian rasterizer with a hand-written backward, in numba.

Why our own kernel: gsplat's rasterizer is CUDA only (on CPU it tries to JIT-compile its
CUDA extension), taichi-splatting needs GPU shared memory, and the Warp-based rasterizers
refuse CPU tensors. A pure-torch tiled version reached ~0.6 it/s at 20k Gaussians; numba
gives compiled, parallel loops with no build step. bench/rasterizer.py (20k Gaussians,
128x128, 5 channels, forward + backward, 2 threads on the 2-core box): ~26 it/s, ~1300x
the dense torch reference (with torch's OpenMP workers waiting passively, which
dexfruit.fruitsplat sets up: see its __init__).

The algorithm is 3DGS's: bin Gaussians into 16x16 tiles, keep each tile's list nearest
first, blend front to back with early stop, and in the backward pass walk each pixel's list
back to front from the saved final transmittance and last contributor. Two departures for
speed on a CPU, neither changing a result: each Gaussian touches only the pixels inside its
exact alpha >= 1/255 box (as gsplat 1.5's opacity-aware extent) rather than its whole tile,
and the loops go Gaussian-outer, pixel-inner, so a Gaussian's data is read once per tile.
Per-entry gradients are written to their own rows and summed afterwards, which needs no
atomics and is deterministic. The projection is fused into numba loops too (FusedProjection):
as ~150 small torch ops it cost as much as the rasterization.
"""

from __future__ import annotations

import math
import os

import numba
import numpy as np
import torch
from numba import njit, prange
from torch import Tensor

from dexfruit.fruitsplat.rasterize.projection import ALPHA_MAX, ALPHA_MIN, EPS2D, NEAR_PLANE, T_MIN

# numba's "omp" layer brings a second OpenMP runtime beside torch's, and the two pools spin
# against each other: a training step measured 3-8x slower than with "workqueue". The user's
# NUMBA_THREADING_LAYER still wins. (workqueue: call the kernels from one thread at a time.)
if "NUMBA_THREADING_LAYER" not in os.environ:
    numba.config.THREADING_LAYER = "workqueue"

TILE = 16
_F32 = np.float32
_ALPHA_MIN, _ALPHA_MAX, _T_MIN = _F32(ALPHA_MIN), _F32(ALPHA_MAX), _F32(T_MIN)
_LOG_ALPHA_MIN = math.log(ALPHA_MIN)


@njit(cache=True)
def _bin(
    means2d: np.ndarray,
    conics: np.ndarray,
    opacities: np.ndarray,
    order: np.ndarray,
    width: int,
    height: int,
    tiles_x: int,
    tiles_y: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Packed data and pixel boxes of the Gaussians in ``order`` (row j = order[j], so that
    the nearest-first tile lists read memory in increasing order), and the lists (CSR)."""
    m = order.shape[0]
    gdata = np.zeros((m, 7), np.float32)  # mx, my, conic a, b, c, opacity, sigma cutoff
    boxes = np.zeros((m, 4), np.int32)  # x0, x1, y0, y1, inclusive pixel indices
    kept = np.zeros(m, np.bool_)
    counts = np.zeros(tiles_x * tiles_y + 1, np.int64)
    for j in range(m):
        g = order[j]
        op = np.float64(opacities[g])
        a, b, c = np.float64(conics[g, 0]), np.float64(conics[g, 1]), np.float64(conics[g, 2])
        det = a * c - b * b
        if not (op > ALPHA_MIN and det > 0.0):
            continue
        cutoff = math.log(op) - _LOG_ALPHA_MIN  # alpha < ALPHA_MIN wherever sigma > cutoff
        ext = math.sqrt(2.0 * cutoff) * 1.001 + 1e-3  # Mahalanobis extent, with a margin
        rx, ry = ext * math.sqrt(c / det), ext * math.sqrt(a / det)
        mx, my = np.float64(means2d[g, 0]), np.float64(means2d[g, 1])
        x0, x1 = max(0.0, math.ceil(mx - rx - 0.5)), min(width - 1.0, math.floor(mx + rx - 0.5))
        y0, y1 = max(0.0, math.ceil(my - ry - 0.5)), min(height - 1.0, math.floor(my + ry - 0.5))
        if not (x0 <= x1 and y0 <= y1):
            continue
        kept[j] = True
        boxes[j, 0], boxes[j, 1], boxes[j, 2], boxes[j, 3] = int(x0), int(x1), int(y0), int(y1)
        gdata[j, 0], gdata[j, 1] = means2d[g, 0], means2d[g, 1]
        gdata[j, 2], gdata[j, 3], gdata[j, 4] = conics[g, 0], conics[g, 1], conics[g, 2]
        gdata[j, 5], gdata[j, 6] = opacities[g], cutoff * 1.001 + 1e-3
        for ty in range(boxes[j, 2] // TILE, boxes[j, 3] // TILE + 1):
            for tx in range(boxes[j, 0] // TILE, boxes[j, 1] // TILE + 1):
                counts[ty * tiles_x + tx + 1] += 1
    offsets = np.cumsum(counts)
    cursor = offsets[:-1].copy()
    ids = np.empty(offsets[-1], np.int32)
    for j in range(m):
        if kept[j]:
            for ty in range(boxes[j, 2] // TILE, boxes[j, 3] // TILE + 1):
                for tx in range(boxes[j, 0] // TILE, boxes[j, 1] // TILE + 1):
                    t = ty * tiles_x + tx
                    ids[cursor[t]] = j
                    cursor[t] += 1
    return gdata, boxes, offsets, ids


@njit(parallel=True, fastmath=False, cache=True)
def _forward(
    gdata: np.ndarray,
    boxes: np.ndarray,
    offsets: np.ndarray,
    ids: np.ndarray,
    colors: np.ndarray,
    width: int,
    height: int,
    tiles_x: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Premultiplied image, final transmittance and one-past-last contributing entry."""
    n_ch = colors.shape[1]
    half, one = np.float32(0.5), np.float32(1.0)
    image = np.zeros((height, width, n_ch), np.float32)
    trans_out = np.ones((height, width), np.float32)
    last_out = np.zeros((height, width), np.int64)
    for t in prange(offsets.shape[0] - 1):
        ox, oy = (t % tiles_x) * TILE, (t // tiles_x) * TILE
        tw, th = min(TILE, width - ox), min(TILE, height - oy)
        trans = np.ones((th, tw), np.float32)
        acc = np.zeros((th, tw, n_ch), np.float32)
        last = np.full((th, tw), offsets[t], np.int64)
        done = np.zeros((th, tw), np.bool_)
        n_open = tw * th
        for e in range(offsets[t], offsets[t + 1]):
            if n_open == 0:
                break
            g = ids[e]
            mx, my, ca, cb, cc, op, cutoff = (
                gdata[g, 0],
                gdata[g, 1],
                gdata[g, 2],
                gdata[g, 3],
                gdata[g, 4],
                gdata[g, 5],
                gdata[g, 6],
            )
            for py in range(max(boxes[g, 2], oy), min(boxes[g, 3], oy + th - 1) + 1):
                dy = my - (np.float32(py) + half)
                i = py - oy
                for px in range(max(boxes[g, 0], ox), min(boxes[g, 1], ox + tw - 1) + 1):
                    j = px - ox
                    if done[i, j]:
                        continue
                    dx = mx - (np.float32(px) + half)
                    sigma = half * (ca * dx * dx + cc * dy * dy) + cb * dx * dy
                    if not sigma <= cutoff:  # also skips NaN
                        continue
                    alpha = min(_ALPHA_MAX, op * np.exp(-sigma))
                    if alpha < _ALPHA_MIN:
                        continue
                    t_here = trans[i, j]
                    t_next = t_here * (one - alpha)
                    if t_next < _T_MIN:
                        done[i, j] = True
                        n_open -= 1
                        continue
                    w = alpha * t_here
                    for ch in range(n_ch):
                        acc[i, j, ch] += colors[g, ch] * w
                    trans[i, j] = t_next
                    last[i, j] = e + 1
        image[oy : oy + th, ox : ox + tw] = acc
        trans_out[oy : oy + th, ox : ox + tw] = trans
        last_out[oy : oy + th, ox : ox + tw] = last
    return image, trans_out, last_out


@njit(parallel=True, fastmath=False, cache=True)
def _backward(
    gdata: np.ndarray,
    boxes: np.ndarray,
    offsets: np.ndarray,
    ids: np.ndarray,
    colors: np.ndarray,
    trans_final: np.ndarray,
    last_in: np.ndarray,
    v_image: np.ndarray,
    v_alpha: np.ndarray,
    k_geo: int,
    tiles_x: int,
) -> np.ndarray:
    """Per tile-list entry: d/d(mean x, mean y, conic a, b, c, opacity, colour channels)."""
    height, width, n_ch = v_image.shape
    half, one = np.float32(0.5), np.float32(1.0)
    v_entry = np.zeros((ids.shape[0], 6 + n_ch), np.float32)
    for t in prange(offsets.shape[0] - 1):
        ox, oy = (t % tiles_x) * TILE, (t // tiles_x) * TILE
        tw, th = min(TILE, width - ox), min(TILE, height - oy)
        trans = trans_final[oy : oy + th, ox : ox + tw].copy()
        last = last_in[oy : oy + th, ox : ox + tw]
        behind = np.zeros((th, tw, k_geo), np.float32)  # colour composited behind, per pixel
        for e in range(last.max() - 1, offsets[t] - 1, -1):
            g = ids[e]
            mx, my, ca, cb, cc, op, cutoff = (
                gdata[g, 0],
                gdata[g, 1],
                gdata[g, 2],
                gdata[g, 3],
                gdata[g, 4],
                gdata[g, 5],
                gdata[g, 6],
            )
            v_mx = v_my = v_a = v_b = v_c = v_op = np.float32(0.0)
            for py in range(max(boxes[g, 2], oy), min(boxes[g, 3], oy + th - 1) + 1):
                dy = my - (np.float32(py) + half)
                i = py - oy
                for px in range(max(boxes[g, 0], ox), min(boxes[g, 1], ox + tw - 1) + 1):
                    j = px - ox
                    if e >= last[i, j]:
                        continue
                    dx = mx - (np.float32(px) + half)
                    sigma = half * (ca * dx * dx + cc * dy * dy) + cb * dx * dy
                    if not sigma <= cutoff:  # also skips NaN
                        continue
                    gauss = np.exp(-sigma)
                    raw = op * gauss
                    alpha = min(_ALPHA_MAX, raw)
                    if alpha < _ALPHA_MIN:
                        continue
                    keep = one - alpha
                    t_here = trans[i, j] / keep
                    trans[i, j] = t_here
                    w = alpha * t_here
                    for ch in range(n_ch):
                        v_entry[e, 6 + ch] += w * v_image[py, px, ch]
                    v_al = np.float32(0.0)
                    for ch in range(k_geo):
                        col = colors[g, ch]
                        v_al += (col - behind[i, j, ch]) * v_image[py, px, ch]
                        behind[i, j, ch] = alpha * col + keep * behind[i, j, ch]
                    v_al = v_al * t_here + v_alpha[py, px] * trans_final[py, px] / keep
                    if raw <= _ALPHA_MAX:
                        v_op += gauss * v_al
                        v_sigma = -raw * v_al
                        v_mx += v_sigma * (ca * dx + cb * dy)
                        v_my += v_sigma * (cb * dx + cc * dy)
                        v_a += v_sigma * half * dx * dx
                        v_b += v_sigma * dx * dy
                        v_c += v_sigma * half * dy * dy
            v_entry[e, 0], v_entry[e, 1], v_entry[e, 2] = v_mx, v_my, v_a
            v_entry[e, 3], v_entry[e, 4], v_entry[e, 5] = v_b, v_c, v_op
    return v_entry


@njit(cache=True)
def _sum_entries(ids: np.ndarray, v_entry: np.ndarray, n: int) -> np.ndarray:
    """Sum the per-entry gradients into per-Gaussian rows."""
    out = np.zeros((n, v_entry.shape[1]), np.float32)
    for e in range(ids.shape[0]):
        g = ids[e]
        for d in range(v_entry.shape[1]):
            out[g, d] += v_entry[e, d]
    return out


@njit(cache=True)
def _quat_rot(qw: float, qx: float, qy: float, qz: float) -> tuple:
    """Rows of the rotation matrix of a unit wxyz quaternion (as projection.quat_to_rotmat)."""
    return (
        (1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)),
        (2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)),
        (2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)),
    )


@njit(cache=True)
def _row_times(v: tuple, m: tuple) -> tuple:
    """Row vector times 3x3 matrix (rows)."""
    return (
        v[0] * m[0][0] + v[1] * m[1][0] + v[2] * m[2][0],
        v[0] * m[0][1] + v[1] * m[1][1] + v[2] * m[2][1],
        v[0] * m[0][2] + v[1] * m[1][2] + v[2] * m[2][2],
    )


@njit(cache=True)
def _outer2(a: tuple, b: tuple, c: tuple, d: tuple) -> tuple:
    """Rows of a b^T + c d^T for 3-vectors."""
    return (
        (a[0] * b[0] + c[0] * d[0], a[0] * b[1] + c[0] * d[1], a[0] * b[2] + c[0] * d[2]),
        (a[1] * b[0] + c[1] * d[0], a[1] * b[1] + c[1] * d[1], a[1] * b[2] + c[1] * d[2]),
        (a[2] * b[0] + c[2] * d[0], a[2] * b[1] + c[2] * d[1], a[2] * b[2] + c[2] * d[2]),
    )


@njit(cache=True)
def _dot(u: tuple, v: tuple) -> float:
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


@njit(cache=True)
def _project_one(
    means: np.ndarray,
    quats: np.ndarray,
    scales: np.ndarray,
    g: int,
    view: np.ndarray,
    intr: np.ndarray,
    width: int,
    height: int,
) -> tuple:
    """The forward quantities of one Gaussian that the backward pass needs too."""
    w0 = (view[0, 0], view[0, 1], view[0, 2])
    w1 = (view[1, 0], view[1, 1], view[1, 2])
    w2 = (view[2, 0], view[2, 1], view[2, 2])
    m = (means[g, 0], means[g, 1], means[g, 2])
    px, py, pz = _dot(w0, m) + view[0, 3], _dot(w1, m) + view[1, 3], _dot(w2, m) + view[2, 3]
    front = pz > NEAR_PLANE
    z = pz if front else 1.0
    fx, fy, cx, cy = intr[0, 0], intr[1, 1], intr[0, 2], intr[1, 2]
    lim_xn, lim_xp = cx / fx + 0.15 * width / fx, (width - cx) / fx + 0.15 * width / fx
    lim_yn, lim_yp = cy / fy + 0.15 * height / fy, (height - cy) / fy + 0.15 * height / fy
    ux, uy = px / z, py / z
    clamped_x, clamped_y = not -lim_xn <= ux <= lim_xp, not -lim_yn <= uy <= lim_yp
    tx = z * min(max(ux, -lim_xn), lim_xp)
    ty = z * min(max(uy, -lim_yn), lim_yp)
    norm = math.sqrt(quats[g, 0] ** 2 + quats[g, 1] ** 2 + quats[g, 2] ** 2 + quats[g, 3] ** 2)
    q = (quats[g, 0] / norm, quats[g, 1] / norm, quats[g, 2] / norm, quats[g, 3] / norm)
    rot = _quat_rot(q[0], q[1], q[2], q[3])
    al0, be0, al1, be1 = fx / z, fx * tx / (z * z), fy / z, fy * ty / (z * z)
    jw0 = (al0 * w0[0] - be0 * w2[0], al0 * w0[1] - be0 * w2[1], al0 * w0[2] - be0 * w2[2])
    jw1 = (al1 * w1[0] - be1 * w2[0], al1 * w1[1] - be1 * w2[1], al1 * w1[2] - be1 * w2[2])
    u0, u1 = _row_times(jw0, rot), _row_times(jw1, rot)
    s = (scales[g, 0], scales[g, 1], scales[g, 2])
    b0 = (u0[0] * s[0], u0[1] * s[1], u0[2] * s[2])
    b1 = (u1[0] * s[0], u1[1] * s[1], u1[2] * s[2])
    a, b, c = _dot(b0, b0) + EPS2D, _dot(b0, b1), _dot(b1, b1) + EPS2D
    cam = (px, py, z, tx, ty, front, clamped_x, clamped_y)
    return cam, norm, q, rot, jw0, jw1, u0, u1, s, b0, b1, a, b, c


@njit(fastmath=False, cache=True)
def _project_fwd(
    means: np.ndarray,
    quats: np.ndarray,
    scales: np.ndarray,
    view: np.ndarray,
    intr: np.ndarray,
    width: int,
    height: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """means2d, conics, radii and valid: projection.project's maths, fused, in float64."""
    n = means.shape[0]
    means2d, conics = np.zeros((n, 2)), np.zeros((n, 3))
    radii, valid = np.zeros(n, np.int32), np.zeros(n, np.bool_)
    fx, fy, cx, cy = intr[0, 0], intr[1, 1], intr[0, 2], intr[1, 2]
    for g in range(n):
        cam, _, _, _, _, _, _, _, _, _, _, a, b, c = _project_one(
            means, quats, scales, g, view, intr, width, height
        )
        px, py, z, front = cam[0], cam[1], cam[2], cam[5]
        det = a * c - b * b
        ok = front and det > 0
        det = det if ok else 1.0
        conics[g, 0], conics[g, 1], conics[g, 2] = c / det, -b / det, a / det
        mx, my = fx * px / z + cx, fy * py / z + cy
        means2d[g, 0], means2d[g, 1] = mx, my
        mid = 0.5 * (a + c)
        r = math.ceil(3.0 * math.sqrt(mid + math.sqrt(max(mid * mid - det, 0.1))))
        if ok and mx + r > 0 and mx - r < width and my + r > 0 and my - r < height:
            valid[g], radii[g] = True, r
    return means2d, conics, radii, valid


@njit(fastmath=False, cache=True)
def _project_bwd(
    means: np.ndarray,
    quats: np.ndarray,
    scales: np.ndarray,
    view: np.ndarray,
    intr: np.ndarray,
    width: int,
    height: int,
    v_means2d: np.ndarray,
    v_conics: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gradients of means, quats and scales: _project_fwd's chain rule, step by step back."""
    n = means.shape[0]
    v_means, v_quats, v_scales = np.zeros((n, 3)), np.zeros((n, 4)), np.zeros((n, 3))
    fx, fy = intr[0, 0], intr[1, 1]
    for g in range(n):
        cam, norm, q, rot, jw0, jw1, u0, u1, s, b0, b1, a, b, c = _project_one(
            means, quats, scales, g, view, intr, width, height
        )
        px, py, z, tx, ty, front, clamped_x, clamped_y = cam
        det = a * c - b * b
        vqa, vqb, vqc = v_conics[g, 0], v_conics[g, 1], v_conics[g, 2]
        if front and det > 0:  # conic = (c, -b, a) / det
            d2 = det * det
            v_a = (-vqa * c * c + vqb * b * c + vqc * (det - a * c)) / d2
            v_b = (2 * vqa * b * c - vqb * (det + 2 * b * b) + 2 * vqc * a * b) / d2
            v_c = (vqa * (det - a * c) + vqb * a * b - vqc * a * a) / d2
        else:  # det was replaced by 1
            v_a, v_b, v_c = vqc, -vqb, vqa
        # b_r = u_r * s, a = |b0|^2, b = b0.b1, c = |b1|^2
        v_b0 = (
            2 * v_a * b0[0] + v_b * b1[0],
            2 * v_a * b0[1] + v_b * b1[1],
            2 * v_a * b0[2] + v_b * b1[2],
        )
        v_b1 = (
            2 * v_c * b1[0] + v_b * b0[0],
            2 * v_c * b1[1] + v_b * b0[1],
            2 * v_c * b1[2] + v_b * b0[2],
        )
        for j in range(3):
            v_scales[g, j] = v_b0[j] * u0[j] + v_b1[j] * u1[j]
        v_u0 = (v_b0[0] * s[0], v_b0[1] * s[1], v_b0[2] * s[2])
        v_u1 = (v_b1[0] * s[0], v_b1[1] * s[1], v_b1[2] * s[2])
        # u_r = jw_r @ rot
        v_jw0 = (_dot(rot[0], v_u0), _dot(rot[1], v_u0), _dot(rot[2], v_u0))
        v_jw1 = (_dot(rot[0], v_u1), _dot(rot[1], v_u1), _dot(rot[2], v_u1))
        r = _outer2(jw0, v_u0, jw1, v_u1)  # gradient of rot
        # jw0 = (fx / z) W0 - (fx tx / z^2) W2, likewise jw1; means2d = f (x, y) / z + c
        w0 = (view[0, 0], view[0, 1], view[0, 2])
        w1 = (view[1, 0], view[1, 1], view[1, 2])
        w2 = (view[2, 0], view[2, 1], view[2, 2])
        v_al0, v_be0 = _dot(v_jw0, w0), -_dot(v_jw0, w2)
        v_al1, v_be1 = _dot(v_jw1, w1), -_dot(v_jw1, w2)
        v_tx, v_ty = fx / (z * z) * v_be0, fy / (z * z) * v_be1
        v_x = fx / z * v_means2d[g, 0]
        v_y = fy / z * v_means2d[g, 1]
        v_z = -fx / (z * z) * v_al0 - 2 * fx * tx / z**3 * v_be0
        v_z += -fy / (z * z) * v_al1 - 2 * fy * ty / z**3 * v_be1
        v_z -= (fx * px * v_means2d[g, 0] + fy * py * v_means2d[g, 1]) / (z * z)
        if clamped_x:
            v_z += tx / z * v_tx
        else:
            v_x += v_tx
        if clamped_y:
            v_z += ty / z * v_ty
        else:
            v_y += v_ty
        if not front:
            v_z = 0.0
        for j in range(3):
            v_means[g, j] = w0[j] * v_x + w1[j] * v_y + w2[j] * v_z
        qw, qx, qy, qz = q
        v_qn = (
            2
            * (
                -qz * r[0][1]
                + qy * r[0][2]
                + qz * r[1][0]
                - qx * r[1][2]
                - qy * r[2][0]
                + qx * r[2][1]
            ),
            2
            * (
                qy * r[0][1]
                + qz * r[0][2]
                + qy * r[1][0]
                - 2 * qx * r[1][1]
                - qw * r[1][2]
                + qz * r[2][0]
                + qw * r[2][1]
                - 2 * qx * r[2][2]
            ),
            2
            * (
                -2 * qy * r[0][0]
                + qx * r[0][1]
                + qw * r[0][2]
                + qx * r[1][0]
                + qz * r[1][2]
                - qw * r[2][0]
                + qz * r[2][1]
                - 2 * qy * r[2][2]
            ),
            2
            * (
                -2 * qz * r[0][0]
                - qw * r[0][1]
                + qx * r[0][2]
                + qw * r[1][0]
                - 2 * qz * r[1][1]
                + qy * r[1][2]
                + qx * r[2][0]
                + qy * r[2][1]
            ),
        )
        dot = qw * v_qn[0] + qx * v_qn[1] + qy * v_qn[2] + qz * v_qn[3]
        for j in range(4):
            v_quats[g, j] = (v_qn[j] - q[j] * dot) / norm
    return v_means, v_quats, v_scales


class FusedProjection(torch.autograd.Function):
    """(means, quats, scales) -> (means2d, conics, radii, valid): projection.project in numba.

    Serial loops (a few ms at 20k Gaussians, and far quicker to compile than parallel ones).
    The camera (viewmat, K) gets no gradient here, so ``rasterize`` uses the torch projection
    when it needs one.
    """

    @staticmethod
    def forward(
        ctx: torch.autograd.function.FunctionCtx,
        means: Tensor,
        quats: Tensor,
        scales: Tensor,
        viewmat: Tensor,
        K: Tensor,
        width: int,
        height: int,
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        args = [np.ascontiguousarray(t.detach().double().numpy()) for t in (means, quats, scales)]
        cam = [np.ascontiguousarray(t.detach().double().numpy()) for t in (viewmat, K)]
        ctx.saved = (*args, *cam, width, height)
        means2d, conics, radii, valid = _project_fwd(*args, *cam, width, height)
        dtype = means.dtype
        out = (torch.from_numpy(means2d).to(dtype), torch.from_numpy(conics).to(dtype))
        radii_t, valid_t = torch.from_numpy(radii), torch.from_numpy(valid)
        ctx.mark_non_differentiable(radii_t, valid_t)
        return (*out, radii_t, valid_t)

    @staticmethod
    def backward(
        ctx: torch.autograd.function.FunctionCtx,
        v_means2d: Tensor,
        v_conics: Tensor,
        _v_radii: Tensor,
        _v_valid: Tensor,
    ) -> tuple[Tensor | None, ...]:
        grads = _project_bwd(
            *ctx.saved,
            np.ascontiguousarray(v_means2d.double().numpy()),
            np.ascontiguousarray(v_conics.double().numpy()),
        )
        dtype = v_means2d.dtype
        return (*(torch.from_numpy(g).to(dtype) for g in grads), None, None, None, None)


def _np32(x: Tensor) -> np.ndarray:
    return np.ascontiguousarray(x.detach().to(torch.float32).numpy())


class TileRasterize(torch.autograd.Function):
    """(means2d, conics, colors, opacities) -> (premultiplied image, alpha), numba kernels.

    Only colour channels below ``k_geo`` send gradient to the geometry inputs (means2d,
    conics, opacities); every channel sends gradient to its own colours.
    """

    @staticmethod
    def forward(
        ctx: torch.autograd.function.FunctionCtx,
        means2d: Tensor,
        conics: Tensor,
        colors: Tensor,
        opacities: Tensor,
        order: Tensor,
        width: int,
        height: int,
        k_geo: int,
    ) -> tuple[Tensor, Tensor]:
        numba.set_num_threads(min(torch.get_num_threads(), numba.config.NUMBA_NUM_THREADS))
        tiles_x, tiles_y = -(-width // TILE), -(-height // TILE)
        gdata, boxes, offsets, ids = _bin(
            _np32(means2d),
            _np32(conics),
            _np32(opacities),
            order.numpy().astype(np.int64),
            width,
            height,
            tiles_x,
            tiles_y,
        )
        cols = _np32(colors[order])
        image, trans, last = _forward(gdata, boxes, offsets, ids, cols, width, height, tiles_x)
        ctx.saved = (gdata, boxes, offsets, ids, cols, trans, last, tiles_x, k_geo)
        ctx.order, ctx.n = order, means2d.shape[0]
        dtype = means2d.dtype
        return torch.from_numpy(image).to(dtype), torch.from_numpy(1.0 - trans).to(dtype)

    @staticmethod
    def backward(
        ctx: torch.autograd.function.FunctionCtx, v_image: Tensor, v_alpha: Tensor
    ) -> tuple[Tensor | None, ...]:
        gdata, boxes, offsets, ids, cols, trans, last, tiles_x, k_geo = ctx.saved
        v_entry = _backward(
            gdata,
            boxes,
            offsets,
            ids,
            cols,
            trans,
            last,
            _np32(v_image),
            _np32(v_alpha),
            k_geo,
            tiles_x,
        )
        v_sorted = torch.from_numpy(_sum_entries(ids, v_entry, gdata.shape[0]))
        v = torch.zeros((ctx.n, v_sorted.shape[1]), dtype=v_image.dtype)
        v[ctx.order] = v_sorted.to(v_image.dtype)
        return v[:, :2], v[:, 2:5], v[:, 6:], v[:, 5], None, None, None, None


def rasterize_tiles(
    means2d: Tensor,
    conics: Tensor,
    colors: Tensor,
    opacities: Tensor,
    order: Tensor,
    width: int,
    height: int,
    geometry_channels: int,
) -> tuple[Tensor, Tensor]:
    """(H, W, C) premultiplied image and (H, W) alpha; see ``TileRasterize``."""
    return TileRasterize.apply(
        means2d, conics, colors, opacities, order, width, height, geometry_channels
    )
