"""Procedural fruit shapes: mesh, skin texture, damage patches and a fast radial lookup.

Body frame (all arrays here use it): origin at the fruit's centre, the midpoint of its long
axis; long axis along +z; stem/calyx end at +z (a strawberry's tip points to -z). Every fruit
is star-shaped about the origin, so its surface is one radial function r(theta, phi), with
theta the polar angle from +z in [0, pi] and phi = atan2(y, x) in [-pi, pi). `length` is the
extent along z and `width` the largest diameter (caliper width) of the outline seen along z.

Everything is parameterised by the same angles (theta, phi), so the pieces agree:

* the shape is built on a fine lattice uniform in theta and phi (GRID_THETA x GRID_PHI
  intervals); the mesh vertices are every MESH_STRIDE-th node of it (one vertex per pole);
* `radius()` interpolates bilinearly on a second (theta, phi) lattice of the same surface,
  uniform not in the angles but in q = cos(theta) / (|cos(theta)| + sin(theta)) and in the
  "diamond angle" of phi (LOOKUP_Q x LOOKUP_D intervals): both are monotonic in the angles
  and need no trigonometry at query time, which keeps 50k lookups under ~2 ms;
* the texture is equirectangular in the same angles: texture column <-> phi, row <-> theta,
  texcoord (u, v) = ((phi + pi) / 2pi, theta / pi), row 0 at the +z pole;
* damage lives on N_PATCHES patches centred on a golden-angle (Fibonacci) spiral whose polar
  angles follow the fruit's own area-versus-theta curve, so patches have near-equal areas on
  smooth fruit (within ~25%; a blackberry's bumps spread them more). Each mesh face belongs
  to its nearest patch centre, so patch areas sum to the surface area; each texel shows its
  nearest patch.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from dexfruit.sim.catalogue import FruitInstance, FruitSpec

GRID_THETA = 384
GRID_PHI = 768
LOOKUP_Q = 512
LOOKUP_D = 1024
MESH_STRIDE = 8
TEXTURE_SHAPE = (256, 512)
N_PATCHES = 2000

_GOLDEN_ANGLE = np.pi * (3.0 - np.sqrt(5.0))
_PROFILE_SAMPLES = 1025
_FIT_ITERATIONS = 5
_FILLET = 0.1
_SINK = 0.3

RGB = tuple[float, float, float]
Profile = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True, eq=False)
class FruitGeometry:
    """One generated fruit: what the scene, the tactile model and the damage model share."""

    kind: str
    vertices: np.ndarray  # (V, 3) float64, body frame, metres
    faces: np.ndarray  # (F, 3) int32, counter-clockwise seen from outside
    texcoords: np.ndarray  # (T, 2) float32 in [0, 1]
    face_texcoords: np.ndarray  # (F, 3) int32 indices into texcoords
    patch_positions: np.ndarray  # (P, 3) float64, on the surface
    patch_normals: np.ndarray  # (P, 3) float64, unit, outward
    patch_areas: np.ndarray  # (P,) float64, m^2
    base_texture: np.ndarray  # (H, W, 3) uint8, undamaged skin
    texel_patch: np.ndarray  # (H, W) int32, patch shown by each texel
    bruise_mottle: np.ndarray  # (H, W) float32 in (0, 1], per-texel bruise strength
    radius_grid: np.ndarray  # (LOOKUP_Q + 1, LOOKUP_D + 1) float32, r on the lookup lattice
    length: float
    width: float
    volume: float  # m^3
    surface_area: float  # m^2

    def radius(self, directions: np.ndarray) -> np.ndarray:
        """Surface radius along unit `directions` (..., 3): what a touching probe meets."""
        return _lookup(self.radius_grid, directions)

    def surface_points(self, directions: np.ndarray) -> np.ndarray:
        """Surface points along unit `directions` (..., 3)."""
        d = np.asarray(directions, dtype=np.float64)
        return d * self.radius(d)[..., None]


def _lookup(grid: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Bilinear lookup on the (q, diamond) lattice; in-place float32 arithmetic for speed."""
    d = np.asarray(directions, dtype=np.float32)
    shape = d.shape[:-1]
    x, y, z = d.reshape(-1, 3).T.copy()
    n_q, n_d = grid.shape[0] - 1, grid.shape[1] - 1
    rho = np.hypot(x, y)
    s = np.abs(x)
    s += np.abs(y)
    s += 1e-30  # on the axis any phi will do: the pole rows are constant
    x /= s
    x += 1.0
    fd = np.copysign(x, y, out=x)
    np.subtract(2.0, fd, out=fd)  # diamond angle in [0, 4): 1 - u for y >= 0, 3 + u below
    fd *= n_d / 4.0
    a = np.abs(z)
    a += rho
    z /= a
    fq = np.subtract(1.0, z, out=z)  # 0 at +z, 2 at -z
    fq *= n_q / 2.0
    i = fq.astype(np.int32)
    np.minimum(i, n_q - 1, out=i)
    j = fd.astype(np.int32)
    np.minimum(j, n_d - 1, out=j)
    fq -= i
    fd -= j
    k = i * (n_d + 1)
    k += j
    flat = grid.ravel()
    top, top_next = flat[k], flat[k + 1]
    k += n_d + 1
    bottom, bottom_next = flat[k], flat[k + 1]
    top_next -= top
    top_next *= fd
    top_next += top
    bottom_next -= bottom
    bottom_next *= fd
    bottom_next += bottom
    bottom_next -= top_next
    bottom_next *= fq
    bottom_next += top_next
    return bottom_next.astype(np.float64).reshape(shape)


def _lookup_angles() -> tuple[np.ndarray, np.ndarray]:
    """(theta, phi) of the lookup lattice nodes, phi including the wrap-around column."""
    q = 1.0 - 2.0 * np.arange(LOOKUP_Q + 1) / LOOKUP_Q
    theta = np.arctan2(1.0 - np.abs(q), q)
    diamond = 4.0 * np.arange(LOOKUP_D + 1) / LOOKUP_D
    u = np.where(diamond < 2.0, 1.0 - diamond, diamond - 3.0)
    phi = np.where(diamond < 2.0, 1.0, -1.0) * np.arctan2(1.0 - np.abs(u), u)
    return theta, phi


# ------------------------------------------------------------------ lattices --
def _lattice() -> tuple[np.ndarray, np.ndarray]:
    """Fine lattice nodes: theta including both poles, phi without the wrap-around column."""
    theta = np.linspace(0.0, np.pi, GRID_THETA + 1)
    phi = -np.pi + 2.0 * np.pi * np.arange(GRID_PHI) / GRID_PHI
    return theta, phi


def _texel_angles() -> tuple[np.ndarray, np.ndarray]:
    """Texel-centre angles of the equirectangular texture."""
    h, w = TEXTURE_SHAPE
    theta = (np.arange(h) + 0.5) * np.pi / h
    phi = -np.pi + (np.arange(w) + 0.5) * 2.0 * np.pi / w
    return theta, phi


def _directions(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Unit vectors (n, m, 3) for a theta x phi lattice."""
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    return np.stack(
        np.broadcast_arrays(st * np.cos(phi)[None], st * np.sin(phi)[None], ct), axis=-1
    )


def _smoothstep(lo: float, hi: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - lo) / (hi - lo), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _angle_diff(a: np.ndarray, b: np.ndarray | float) -> np.ndarray:
    return np.abs((a - b + np.pi) % (2.0 * np.pi) - np.pi)


# ------------------------------------------------------------------- shapes --
@dataclass(frozen=True)
class _Shape:
    """A smooth surface of revolution (with phi-dependent profile) plus drupelet bumps.

    The core is rho(t, phi) for z = z_bottom + t (z_top - z_bottom), t in [0, 1]. Each
    drupelet is a sphere of radius a anchored at the core point c and sunk _SINK * a below
    it (centre at distance s = |c| - _SINK a); along a direction at angle g from c its
    surface lies h(g) = s cos g + sqrt(a^2 - s^2 sin^2 g) - |c| beyond the local core sphere,
    and r = smooth-max(core, core + h_i) over drupelets. Riding on the core keeps r
    continuous (no cliffs at a sphere's silhouette), and sinking the spheres avoids vertical
    walls at their bases, so interpolating r on any lattice stays accurate.
    """

    profile: Profile
    z_bottom: float
    z_top: float
    centres: np.ndarray
    radii: np.ndarray

    def core(self, theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Core radius on a lattice, by inverting the profile curve per phi column."""
        s = np.linspace(0.0, 1.0, _PROFILE_SAMPLES)
        t = 0.5 - 0.5 * np.cos(np.pi * s)  # dense near the poles, where rho changes fast
        z = self.z_bottom + t * (self.z_top - self.z_bottom)
        rho = np.broadcast_to(self.profile(t[None, :], phi[:, None]), (phi.size, t.size))
        ang = np.arctan2(rho, z[None, :])[:, ::-1]
        rad = np.hypot(rho, z[None, :])[:, ::-1]
        ang = np.maximum.accumulate(ang, axis=1)  # guards a non-star profile against interp
        out = np.empty((theta.size, phi.size))
        for j in range(phi.size):
            out[:, j] = np.interp(theta, ang[j], rad[j])
        return out

    def radial(self, theta: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Radius on a lattice and which sphere forms it there (-1 = the core)."""
        core = self.core(theta, phi)
        r = core.copy()
        owner = np.full(r.shape, -1, dtype=np.int32)
        for idx, (c, a) in enumerate(zip(self.centres, self.radii, strict=True)):
            anchor = float(np.linalg.norm(c))
            dist = anchor - _SINK * a
            half = np.arcsin(min(a / dist, 1.0))
            tc = np.arccos(c[2] / anchor)
            pc = np.arctan2(c[1], c[0])
            rows = np.flatnonzero(np.abs(theta - tc) <= half)
            if tc - half <= 0.0 or tc + half >= np.pi:
                cols = np.arange(phi.size)
            else:
                cols = np.flatnonzero(
                    _angle_diff(phi, pc) <= np.arcsin(min(np.sin(half) / np.sin(tc), 1.0))
                )
            if rows.size == 0 or cols.size == 0:
                continue
            block = np.ix_(rows, cols)
            cos_g = _directions(theta[rows], phi[cols]) @ (c / anchor)
            disc = a * a - dist * dist * (1.0 - cos_g * cos_g)
            height = np.where(
                (disc >= 0.0) & (cos_g > 0.0),
                dist * cos_g + np.sqrt(np.maximum(disc, 0.0)) - anchor,
                -np.inf,
            )
            bumped = core[block] + height
            old = r[block]
            # Smooth maximum: the creases between drupelets get a small fillet.
            k = _FILLET * a
            fillet = np.clip(k - np.abs(bumped - old), 0.0, None) / k
            r[block] = np.maximum(old, bumped) + 0.25 * k * fillet * fillet
            owner[block] = np.where(bumped > old, idx, owner[block])
        return r, owner


def _no_spheres() -> tuple[np.ndarray, np.ndarray]:
    return np.zeros((0, 3)), np.zeros(0)


def _strawberry_family(rng: np.random.Generator) -> Callable[[float, float, float], _Shape]:
    """Cone with a rounded tip at -z and wide, flat shoulders near +z, slightly irregular."""
    c = rng.uniform(0.10, 0.25)  # tip bluntness
    b = rng.uniform(0.28, 0.42)  # flatness of the top
    e = rng.uniform([0.03, 0.02, 0.01], [0.07, 0.05, 0.03])
    ph = rng.uniform(-np.pi, np.pi, 3)
    t = np.linspace(0.0, 1.0, 4001)
    peak = float(np.max(np.sqrt(t * (t + c)) * (1.0 - t) ** b))

    def make(half_length: float, half_width: float, dz: float) -> _Shape:
        def profile(t: np.ndarray, phi: np.ndarray) -> np.ndarray:
            wobble = (
                e[0] * np.cos(phi - ph[0]) * (1.0 - t)  # bent tip
                + e[1] * np.cos(2.0 * (phi - ph[1]))  # oval section
                + e[2] * np.cos(3.0 * (phi - ph[2])) * t  # lobed shoulders
            )
            g = np.sqrt(t * (t + c)) * np.clip(1.0 - t, 0.0, None) ** b / peak
            return half_width * g * (1.0 + wobble)

        return _Shape(profile, dz - half_length, dz + half_length, *_no_spheres())

    return make


def _superellipse(t: np.ndarray, p: float) -> np.ndarray:
    s = np.clip(np.abs(2.0 * t - 1.0), 0.0, 1.0)
    return (1.0 - s**p) ** (1.0 / p)


def _tomato_family(rng: np.random.Generator) -> Callable[[float, float, float], _Shape]:
    """Near-sphere with slightly flattened ends and a faint oval/lobed section."""
    p = rng.uniform(2.0, 2.15)
    k = rng.uniform(-0.04, 0.04)  # egg-ness: which end is fuller
    e = rng.uniform([0.005, 0.0], [0.02, 0.015])
    ph = rng.uniform(-np.pi, np.pi, 2)

    def make(half_length: float, half_width: float, dz: float) -> _Shape:
        def profile(t: np.ndarray, phi: np.ndarray) -> np.ndarray:
            s = 2.0 * t - 1.0
            wobble = e[0] * np.cos(2.0 * (phi - ph[0])) + e[1] * np.cos(3.0 * (phi - ph[1])) * (
                1.0 - s * s
            )
            return half_width * _superellipse(t, p) * (1.0 + k * s) * (1.0 + wobble)

        return _Shape(profile, dz - half_length, dz + half_length, *_no_spheres())

    return make


def drupelet_count(length: float) -> int:
    """Drupelets on a blackberry of this length: ~40 on the smallest, ~90 on the largest."""
    return int(np.clip(round(40.0 + 50.0 * (length - 0.019) / 0.021), 40, 90))


def _blackberry_family(
    rng: np.random.Generator, length: float, width: float
) -> Callable[[float, float, float], _Shape]:
    """Drupelet spheres in a phyllotactic spiral on an egg-shaped receptacle (core).

    The top cap around +z carries no drupelets: there the receptacle shows, as on a picked
    berry. Drupelet radius is ~width/9, a little smaller on berries with many drupelets.
    """
    n = int(np.clip(drupelet_count(length) + rng.integers(-3, 4), 40, 90))
    mean_radius = width / 9.0 * (60.0 / n) ** 0.3
    radii = mean_radius * rng.uniform(0.88, 1.12, n)
    p = rng.uniform(2.0, 2.3)
    k = rng.uniform(0.0, 0.12)  # wider towards the stem end
    t_cap = rng.uniform(0.92, 0.95)
    spacing = t_cap / n
    t_i = np.clip((np.arange(n) + 0.5) * spacing + rng.uniform(-0.3, 0.3, n) * spacing, 0, 1)
    phi_i = np.arange(n) * _GOLDEN_ANGLE + rng.uniform(-np.pi, np.pi) + rng.normal(0, 0.12, n)

    def core_profile(t: np.ndarray, phi: np.ndarray, half_width: float) -> np.ndarray:
        return half_width * _superellipse(t, p) * (1.0 + k * (2.0 * t - 1.0))

    def make(half_length: float, half_width: float, dz: float) -> _Shape:
        core_hw = half_width - (1.0 - _SINK) * mean_radius
        z_bottom = dz - half_length + (1.0 - _SINK) * mean_radius
        z_top = dz + half_length - 0.1 * mean_radius
        rho = core_profile(t_i, phi_i, core_hw)
        z = z_bottom + t_i * (z_top - z_bottom)
        centres = np.stack([rho * np.cos(phi_i), rho * np.sin(phi_i), z], axis=1)
        return _Shape(lambda t, phi: core_profile(t, phi, core_hw), z_bottom, z_top, centres, radii)

    return make


def _extents(r: np.ndarray, theta: np.ndarray, phi: np.ndarray) -> tuple[float, float, float]:
    """(z_min, z_max, caliper width) of a lattice surface."""
    z = r * np.cos(theta)[:, None]
    outline = np.max(r * np.sin(theta)[:, None], axis=0)  # xy outline radius per phi
    support = np.max(outline[None, :] * np.cos(phi[None, :] - phi[:, None]), axis=1)
    width = np.max(support + np.roll(support, phi.size // 2))
    return float(z.min()), float(z.max()), float(width)


def _fit(
    make: Callable[[float, float, float], _Shape], length: float, width: float
) -> tuple[_Shape, np.ndarray]:
    """Adjust the family's half-dimensions and z offset until the surface has the target size
    and is centred on its long axis."""
    theta, phi = _lattice()
    half_length, half_width, dz = 0.5 * length, 0.5 * width, 0.0
    for it in range(_FIT_ITERATIONS):
        shape = make(half_length, half_width, dz)
        r, _ = shape.radial(theta, phi)
        z_min, z_max, w = _extents(r, theta, phi)
        errors = (length - (z_max - z_min), width - w, 0.5 * (z_max + z_min))
        if max(abs(x) for x in errors) < 1e-4 * length or it == _FIT_ITERATIONS - 1:
            break
        half_length += 0.5 * errors[0]
        half_width += 0.5 * errors[1]
        dz -= errors[2]
    return shape, r


# --------------------------------------------------------------------- mesh --
def _mesh(r: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Closed lat-long mesh on every MESH_STRIDE-th lattice node, with a texcoord seam."""
    theta, phi = _lattice()
    nt, npf = GRID_THETA // MESH_STRIDE, GRID_PHI // MESH_STRIDE
    rows = np.arange(1, nt) * MESH_STRIDE
    cols = np.arange(npf) * MESH_STRIDE
    ring = _directions(theta[rows], phi[cols]) * r[np.ix_(rows, cols)][..., None]
    vertices = np.concatenate([[[0.0, 0.0, r[0, 0]]], ring.reshape(-1, 3), [[0.0, 0.0, -r[-1, 0]]]])
    south = vertices.shape[0] - 1

    u = np.arange(npf + 1) / npf
    v = np.arange(nt + 1) / nt
    uu, vv = np.meshgrid(u, v)
    uu[[0, -1], :npf] += 0.5 / npf  # pole texcoords sit mid-way between their meridians
    texcoords = np.stack([uu.ravel(), vv.ravel()], axis=1).astype(np.float32)

    def vid(i: np.ndarray, j: np.ndarray) -> np.ndarray:
        return 1 + (i - 1) * npf + j % npf

    def tid(i: np.ndarray, j: np.ndarray) -> np.ndarray:
        return i * (npf + 1) + j

    j = np.arange(npf)
    i = np.arange(1, nt - 1)[:, None]
    faces = [
        np.stack([np.zeros(npf, int), vid(1, j), vid(1, j + 1)], axis=1),
        np.stack([vid(i, j), vid(i + 1, j), vid(i + 1, j + 1)], axis=-1).reshape(-1, 3),
        np.stack([vid(i, j), vid(i + 1, j + 1), vid(i, j + 1)], axis=-1).reshape(-1, 3),
        np.stack([np.full(npf, south), vid(nt - 1, j + 1), vid(nt - 1, j)], axis=1),
    ]
    uvs = [
        np.stack([tid(0, j), tid(1, j), tid(1, j + 1)], axis=1),
        np.stack([tid(i, j), tid(i + 1, j), tid(i + 1, j + 1)], axis=-1).reshape(-1, 3),
        np.stack([tid(i, j), tid(i + 1, j + 1), tid(i, j + 1)], axis=-1).reshape(-1, 3),
        np.stack([tid(nt, j), tid(nt - 1, j + 1), tid(nt - 1, j)], axis=1),
    ]
    return (
        vertices,
        np.concatenate(faces).astype(np.int32),
        texcoords,
        np.concatenate(uvs).astype(np.int32),
    )


def _lattice_volume(r: np.ndarray) -> float:
    """Volume enclosed by the radial surface: integral of r^3 / 3 over the sphere."""
    theta, _ = _lattice()
    per_row = np.mean(r**3, axis=1) / 3.0 * 2.0 * np.pi * np.sin(theta)
    return float(np.trapezoid(per_row, theta))


# ------------------------------------------------------------------ patches --
def _equal_area_spiral(centroids: np.ndarray, areas: np.ndarray, n: int) -> np.ndarray:
    """Directions of a golden-angle spiral whose rings hold equal surface area: Fibonacci
    points, with polar angles taken from the surface's own area-versus-theta curve."""
    theta = np.arccos(np.clip(centroids[:, 2] / np.linalg.norm(centroids, axis=1), -1.0, 1.0))
    edges = np.linspace(0.0, np.pi, GRID_THETA // MESH_STRIDE + 1)
    cdf = np.concatenate([[0.0], np.cumsum(np.histogram(theta, edges, weights=areas)[0])])
    k = np.arange(n)
    t = np.interp((k + 0.5) / n * cdf[-1], cdf, edges)
    phi = k * _GOLDEN_ANGLE
    return np.stack([np.sin(t) * np.cos(phi), np.sin(t) * np.sin(phi), np.cos(t)], axis=1)


# ------------------------------------------------------------------ texture --
def _noise(rng: np.random.Generator, d: np.ndarray, waves: int, freq: float) -> np.ndarray:
    """Smooth, seamless noise in about [-1, 1] on unit directions (..., 3)."""
    k = rng.normal(size=(waves, 3))
    k *= freq / np.linalg.norm(k, axis=1, keepdims=True) * rng.uniform(0.6, 1.4, (waves, 1))
    phase = rng.uniform(0.0, 2.0 * np.pi, waves)
    return np.cos(d @ k.T + phase).sum(axis=-1) * np.sqrt(2.0 / waves)


def _calyx_mask(
    rng: np.random.Generator,
    theta: np.ndarray,
    phi: np.ndarray,
    n_sepals: int,
    length: float,
    half_width: float,
    disc: float,
    taper: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Star of sepals around +z: (inside mask, midrib closeness in [0, 1]) on a texel grid."""
    start = rng.uniform(-np.pi, np.pi)
    inside = np.broadcast_to(theta[:, None] < disc, (theta.size, phi.size)).copy()
    midrib = inside.astype(np.float64)
    for i in range(n_sepals):
        centre = start + 2.0 * np.pi * i / n_sepals + rng.normal(0.0, 0.08)
        reach = length * rng.uniform(0.8, 1.15)
        w = half_width * rng.uniform(0.8, 1.0)
        s = np.clip((theta[:, None] - disc) / (reach - disc), 0.0, 1.0)
        shape = (1.0 - s) ** taper * (0.6 + 1.1 * s) / 0.7
        off = _angle_diff(phi[None, :], centre) / np.maximum(w * shape, 1e-9)
        here = (off < 1.0) & (theta[:, None] < reach)
        inside |= here
        midrib = np.where(here, np.maximum(midrib, 1.0 - off), midrib)
    return inside, midrib


def _strawberry_texture(
    spec: FruitSpec,
    rng: np.random.Generator,
    d: np.ndarray,
    points: np.ndarray,
    theta: np.ndarray,
    phi: np.ndarray,
    centroids: np.ndarray,
    face_area: np.ndarray,
    radius_grid: np.ndarray,
) -> np.ndarray:
    base = np.asarray(spec.base_rgb)
    tt = np.broadcast_to(theta[:, None], d.shape[:2])
    calyx_reach = rng.uniform(0.5, 0.7)
    col = base * (1.0 + 0.07 * _noise(rng, d, 12, 3.0))[..., None]
    pale = 0.4 * np.exp(-np.clip(tt - calyx_reach, 0.0, None) / 0.2)  # paler shoulders
    col += pale[..., None] * (np.array([0.95, 0.6, 0.4]) - col)
    col *= (1.0 - 0.15 * (tt / np.pi) ** 4)[..., None]  # deeper red at the tip

    # Achenes: yellow seeds sunk in dimples, spread evenly over the skin below the calyx.
    area = face_area.sum()
    n_seeds = int(np.clip(area / 4.5e-3**2, 120, 450))
    spacing = np.sqrt(area / n_seeds)
    sdir = _equal_area_spiral(centroids, face_area, n_seeds)
    sdir += rng.normal(0.0, 0.25 * np.sqrt(4.0 * np.pi / n_seeds), sdir.shape)
    sdir /= np.linalg.norm(sdir, axis=1, keepdims=True)
    sdir = sdir[np.arccos(np.clip(sdir[:, 2], -1.0, 1.0)) > 0.9 * calyx_reach]
    seeds = sdir * _lookup(radius_grid, sdir)[:, None]
    _, which = cKDTree(seeds).query(points.reshape(-1, 3))
    offset = points.reshape(-1, 3) - seeds[which]
    sd = sdir[which]
    meridian = np.stack([sd[:, 0] * sd[:, 2], sd[:, 1] * sd[:, 2], sd[:, 2] ** 2 - 1.0], 1)
    meridian /= np.maximum(np.linalg.norm(meridian, axis=1, keepdims=True), 1e-9)
    along = np.einsum("ij,ij->i", offset, meridian)
    dist = np.sqrt((along / 1.5) ** 2 + np.maximum(np.sum(offset**2, 1) - along**2, 0.0))
    dist = dist.reshape(d.shape[:2])
    r_seed, r_dimple = 0.12 * spacing, 0.27 * spacing
    col *= (0.6 + 0.4 * _smoothstep(r_seed, r_dimple, dist))[..., None]
    seed_w = _smoothstep(r_seed, 0.8 * r_seed, dist)
    seed_col = (
        np.asarray(spec.seed_rgb) * (1.05 - 0.35 * np.clip(dist / r_seed, 0, 1) ** 2)[..., None]
    )
    col += seed_w[..., None] * (seed_col - col)

    # Calyx: a star of green sepals over the shoulders and a short stem at the pole.
    n_sepals = int(rng.integers(8, 12))
    inside, midrib = _calyx_mask(
        rng, theta, phi, n_sepals, calyx_reach, np.pi / n_sepals * 0.75, 0.22 * calyx_reach, 0.8
    )
    green = (
        np.asarray(spec.calyx_rgb)
        * (0.75 + 0.3 * midrib + 0.08 * _noise(rng, d, 8, 12.0))[..., None]
    )
    green[tt < 0.07] *= 0.7
    return np.where(inside[..., None], green, col)


def _tomato_texture(
    spec: FruitSpec, rng: np.random.Generator, d: np.ndarray, theta: np.ndarray, phi: np.ndarray
) -> np.ndarray:
    base = np.asarray(spec.base_rgb)
    tt = np.broadcast_to(theta[:, None], d.shape[:2])
    col = base * (1.0 + 0.04 * _noise(rng, d, 10, 2.5))[..., None]
    shoulder = 0.25 * np.exp(-tt / 0.6)
    col += shoulder[..., None] * (np.array([0.95, 0.45, 0.08]) - col)
    speck = 0.12 * _smoothstep(1.2, 2.0, _noise(rng, d, 24, 40.0))  # faint light flecks
    col += speck[..., None] * (np.array([1.0, 0.7, 0.5]) - col)
    n_sepals = int(rng.integers(5, 7))
    reach = rng.uniform(0.45, 0.65)
    inside, midrib = _calyx_mask(
        rng, theta, phi, n_sepals, reach, np.pi / n_sepals * 0.35, 0.1, 1.2
    )
    green = np.asarray(spec.calyx_rgb) * (0.75 + 0.3 * midrib)[..., None]
    green[tt < 0.04] *= 0.7
    return np.where(inside[..., None], green, col)


def _blackberry_texture(
    spec: FruitSpec,
    rng: np.random.Generator,
    shape: _Shape,
    d: np.ndarray,
    theta: np.ndarray,
    phi: np.ndarray,
) -> np.ndarray:
    r, owner = shape.radial(theta, phi)
    points = d * r[..., None]
    on = owner >= 0
    own = np.maximum(owner, 0)
    outward = shape.centres[own] / np.linalg.norm(shape.centres[own], axis=-1, keepdims=True)
    centres = shape.centres[own] - (_SINK * shape.radii[own])[..., None] * outward
    normal = points - centres
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    facing = np.sum(normal * outward, axis=-1)
    light = np.array([0.3, 0.2, 1.0]) / np.linalg.norm([0.3, 0.2, 1.0])
    tangent = light - np.sum(light * outward, -1, keepdims=True) * outward
    glint_dir = outward + 0.6 * tangent
    glint_dir /= np.linalg.norm(glint_dir, axis=-1, keepdims=True)
    glint = _smoothstep(0.95, 0.99, np.sum(normal * glint_dir, axis=-1))

    tone = rng.uniform(0.85, 1.15, shape.radii.size)[own]
    shade = (0.35 + 0.65 * _smoothstep(-0.1, 0.8, facing)) * tone
    col = np.asarray(spec.base_rgb) * shade[..., None]
    high = _smoothstep(0.55, 0.95, facing)[..., None]
    col += high * (np.asarray(spec.seed_rgb) * tone[..., None] - col)
    col += 0.6 * glint[..., None] * (np.array([0.55, 0.5, 0.6]) - col)

    tt = np.broadcast_to(theta[:, None], r.shape)
    receptacle = np.asarray(spec.calyx_rgb) * (0.85 + 0.15 * _noise(rng, d, 8, 20.0))[..., None]
    gap = np.asarray(spec.base_rgb) * 0.3
    core_col = np.where((tt < 0.5)[..., None], receptacle, gap)
    return np.where(on[..., None], col, core_col)


# ---------------------------------------------------------------- generator --
def generate_fruit(spec: FruitSpec, instance: FruitInstance) -> FruitGeometry:
    """Build the shape, texture and patches of one fruit; deterministic in `shape_seed`."""
    rng = np.random.default_rng(instance.shape_seed)
    if spec.shape == "cone":
        make = _strawberry_family(rng)
    elif spec.shape == "sphere":
        make = _tomato_family(rng)
    elif spec.shape == "drupelets":
        make = _blackberry_family(rng, instance.length, instance.width)
    else:
        raise ValueError(f"{spec.kind}: unknown fruit shape {spec.shape!r}")
    shape, r = _fit(make, instance.length, instance.width)
    radius_grid = shape.radial(*_lookup_angles())[0].astype(np.float32)
    vertices, faces, texcoords, face_texcoords = _mesh(r)

    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    face_area = 0.5 * np.linalg.norm(cross, axis=1)

    centroids = tri.mean(axis=1)
    pdir = _equal_area_spiral(centroids, face_area, N_PATCHES)
    patch_positions = pdir * _lookup(radius_grid, pdir)[:, None]
    tree = cKDTree(patch_positions)
    _, face_patch = tree.query(centroids)
    # Each patch keeps at least its nearest face, so none is left without area or normal.
    face_patch[cKDTree(centroids).query(patch_positions)[1]] = np.arange(N_PATCHES)
    patch_areas = np.bincount(face_patch, weights=face_area, minlength=N_PATCHES)
    normals = np.stack(
        [np.bincount(face_patch, weights=0.5 * cross[:, k], minlength=N_PATCHES) for k in range(3)],
        axis=1,
    )
    patch_normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)

    theta, phi = _texel_angles()
    d = _directions(theta, phi)
    points = d * _lookup(radius_grid, d)[..., None]
    texel_patch = tree.query(points.reshape(-1, 3))[1].reshape(TEXTURE_SHAPE).astype(np.int32)
    surface_area = float(face_area.sum())
    if spec.shape == "cone":
        colour = _strawberry_texture(
            spec, rng, d, points, theta, phi, centroids, face_area, radius_grid
        )
    elif spec.shape == "sphere":
        colour = _tomato_texture(spec, rng, d, theta, phi)
    else:
        colour = _blackberry_texture(spec, rng, shape, d, theta, phi)
    base_texture = np.round(np.clip(colour, 0.0, 1.0) * 255.0).astype(np.uint8)
    mottle = np.clip(0.8 + 0.2 * _noise(rng, d, 16, 25.0), 0.5, 1.0).astype(np.float32)

    return FruitGeometry(
        kind=spec.kind,
        vertices=vertices,
        faces=faces,
        texcoords=texcoords,
        face_texcoords=face_texcoords,
        patch_positions=patch_positions,
        patch_normals=patch_normals,
        patch_areas=patch_areas,
        base_texture=base_texture,
        texel_patch=texel_patch,
        bruise_mottle=mottle,
        radius_grid=radius_grid,
        length=instance.length,
        width=instance.width,
        volume=_lattice_volume(r),
        surface_area=surface_area,
    )


# ------------------------------------------------------------------- damage --
def paint_damage(
    geometry: FruitGeometry, damage: np.ndarray, bruise_rgb: RGB, visibility: float
) -> np.ndarray:
    """Skin texture with bruises: texels blend towards `bruise_rgb` by
    visibility * smoothstep(0.15, 0.6, damage of their patch), mottled per texel."""
    strength = visibility * _smoothstep(0.15, 0.6, np.asarray(damage, dtype=np.float64))
    if visibility <= 0.0 or not strength.any():
        return geometry.base_texture.copy()
    w = np.take(strength.astype(np.float32), geometry.texel_patch)
    w *= geometry.bruise_mottle
    base = geometry.base_texture.astype(np.float32)
    out = np.empty_like(geometry.base_texture)
    for c in range(3):  # per channel: faster than broadcasting over a length-3 last axis
        channel = base[..., c]
        blend = np.float32(255.0 * bruise_rgb[c]) - channel
        blend *= w
        blend += channel
        blend += 0.5
        out[..., c] = blend
    return out


def patch_neighbourhood_weights(
    geometry: FruitGeometry, points: np.ndarray, radius: float
) -> np.ndarray:
    """(K, P) area weights of the patches within `radius` (Euclidean) of each point, rows
    summing to 1: averages damage over the tissue under a probe. A point with no patch that
    close gets its nearest patch."""
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    dist = np.linalg.norm(pts[:, None, :] - geometry.patch_positions[None], axis=2)
    w = np.where(dist <= radius, geometry.patch_areas[None], 0.0)
    empty = w.sum(axis=1) == 0.0
    w[empty, np.argmin(dist[empty], axis=1)] = 1.0
    return w / w.sum(axis=1, keepdims=True)


def patches_within(
    geometry: FruitGeometry, point: np.ndarray, radius: float
) -> tuple[np.ndarray, np.ndarray]:
    """Indices and distances (nearest first) of patches within `radius` of a body-frame point."""
    dist = np.linalg.norm(geometry.patch_positions - np.asarray(point, dtype=np.float64), axis=1)
    idx = np.flatnonzero(dist <= radius)
    idx = idx[np.argsort(dist[idx], kind="stable")]
    return idx, dist[idx]
