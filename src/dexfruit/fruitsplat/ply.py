"""Standard 3DGS PLY export, with FruitSplat's `fruit` and `bruise` labels per Gaussian.

The vertex layout is the one the original 3D Gaussian Splatting code writes, so the
common splat viewers (SuperSplat, the antimatter15 WebGL viewer, nerfstudio's exporter
and gsplat's tools) open our files as they are: every property a little-endian float32,

    x y z  nx ny nz  f_dc_0..2  f_rest_0..M-1  opacity  scale_0..2  rot_0..3  fruit bruise

with the normals zero (3DGS writes them, nobody reads them), `opacity` a logit, the
scales logs, the rotation w-first and not necessarily unit, and `f_rest` channel-major:
all red coefficients of bands 1.. first, then all green, then all blue (M = 3 (K - 1)).
`fruit` and `bruise` are probabilities in [0, 1], not logits, so that a person looking at
the file in a viewer or a spreadsheet reads them directly; viewers ignore extra properties.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import plyfile
import torch

from dexfruit.files import atomic_output
from dexfruit.fruitsplat.errors import FruitSplatError
from dexfruit.fruitsplat.splat import GaussianSplat

LABEL_EPS = 1e-6
"""Probabilities are clamped to [eps, 1 - eps] before the logit on reading, so that a
stored 0 or 1 comes back as a large finite logit instead of -inf / inf."""

_BASE_FIELDS = (
    ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", "opacity"]
    + [f"scale_{i}" for i in range(3)]
    + [f"rot_{i}" for i in range(4)]
)
_REQUIRED_FIELDS = [f for f in _BASE_FIELDS if f not in ("nx", "ny", "nz")]
"""What reading needs: normals are optional, as several exporters leave them out."""
_LABEL_FIELDS = ["fruit", "bruise"]


def _field_names(n_rest: int) -> list[str]:
    rest = [f"f_rest_{i}" for i in range(n_rest)]
    return _BASE_FIELDS[:9] + rest + _BASE_FIELDS[9:] + _LABEL_FIELDS


def write_ply(path: Path, splat: GaussianSplat) -> None:
    """Write `splat` as a binary little-endian 3DGS PLY (see the module docstring)."""
    s = splat.detach()
    n, k = len(s), s.sh.shape[1]
    # (N, K-1, 3) -> (N, 3, K-1): all red coefficients, then green, then blue (3DGS order).
    rest = s.sh[:, 1:].transpose(1, 2).reshape(n, 3 * (k - 1))
    columns = [
        s.means,
        torch.zeros(n, 3),
        s.sh[:, 0],
        rest,
        s.opacity_logits[:, None],
        s.log_scales,
        s.quats,
        s.fruit_prob[:, None],
        s.bruise_prob[:, None],
    ]
    values = torch.cat([c.to(torch.float32) for c in columns], dim=1).numpy()
    names = _field_names(3 * (k - 1))
    vertex = np.empty(n, dtype=[(name, "<f4") for name in names])
    for i, name in enumerate(names):
        vertex[name] = values[:, i]
    data = plyfile.PlyData([plyfile.PlyElement.describe(vertex, "vertex")], byte_order="<")
    with atomic_output(path) as f:
        data.write(f)


def read_ply(path: Path) -> GaussianSplat:
    """Read a PLY written by `write_ply` (or any 3DGS PLY that carries `fruit` and `bruise`).

    A plain 3DGS PLY without the two labels is refused rather than read as "all fruit,
    nothing bruised": the labels are what every downstream number is computed from, and
    a default would turn a missing measurement into a confident 0 % bruised.
    """
    path = Path(path)
    if not path.is_file():
        raise FruitSplatError(f"no splat file at {path}")
    try:
        data = plyfile.PlyData.read(str(path))
    except Exception as err:  # plyfile raises several types for malformed files
        raise FruitSplatError(f"{path} is not a readable PLY file ({err})") from err
    if "vertex" not in data:
        raise FruitSplatError(f"{path} has no 'vertex' element; it is not a Gaussian splat PLY")
    vertex = data["vertex"].data
    present = set(vertex.dtype.names or ())
    missing = [f for f in _REQUIRED_FIELDS if f not in present]
    if missing:
        raise FruitSplatError(
            f"{path} is not a 3DGS splat PLY: it lacks {', '.join(missing)} "
            "(3DGS PLYs store x y z, f_dc_*, opacity, scale_*, rot_*)"
        )
    missing = [f for f in _LABEL_FIELDS if f not in present]
    if missing:
        raise FruitSplatError(
            f"{path} is a 3DGS splat PLY without FruitSplat labels (no {', '.join(missing)} "
            "property); bruise analysis needs a splat trained and exported by fruitsplat"
        )
    n_rest = sum(1 for name in present if name.startswith("f_rest_"))
    rest_names = [f"f_rest_{i}" for i in range(n_rest)]
    k = 1 + n_rest // 3
    if n_rest % 3 or math.isqrt(k) ** 2 != k or not present.issuperset(rest_names):
        raise FruitSplatError(
            f"{path} has {n_rest} f_rest_* properties; 3DGS PLYs have f_rest_0 .. "
            "f_rest_{M-1} with M = 3 ((degree + 1)^2 - 1)"
        )

    def col(*names: str) -> torch.Tensor:
        stacked = np.stack([np.asarray(vertex[name], dtype=np.float32) for name in names], 1)
        return torch.from_numpy(stacked)

    n = len(vertex)
    rest = col(*rest_names) if n_rest else torch.zeros(n, 0)
    sh = torch.cat([col("f_dc_0", "f_dc_1", "f_dc_2")[:, None], rest.reshape(n, 3, k - 1).mT], 1)
    fruit = col("fruit")[:, 0].clamp(LABEL_EPS, 1.0 - LABEL_EPS)
    bruise = col("bruise")[:, 0].clamp(LABEL_EPS, 1.0 - LABEL_EPS)
    return GaussianSplat(
        means=col("x", "y", "z"),
        quats=col("rot_0", "rot_1", "rot_2", "rot_3"),
        log_scales=col("scale_0", "scale_1", "scale_2"),
        opacity_logits=col("opacity")[:, 0],
        sh=sh,
        fruit_logits=torch.logit(fruit),
        bruise_logits=torch.logit(bruise),
    )
