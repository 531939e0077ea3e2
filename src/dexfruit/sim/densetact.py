"""Synthetic DenseTact 2.0 frames from a map of how far the gel is pressed in.

The pipeline follows Taxim/TACTO: indentation map -> elastomer smoothing (a
pyramid of Gaussian blurs) -> normals of the deformed dome -> shading change
under the sensor's three coloured lights, plus the dot pattern dragged along
with the gel -> added to the undeformed frame, plus camera noise. The defaults of
`DenseTactConfig` are fitted (`dexfruit.sim.tactile_calibration`) to a real DenseTact 2.0's
undeformed frame and light press: blue-dominant with green and red sectors, one side much
brighter, fine low-contrast dots, and a holding press that changes the frame as much as the
real one (docs/simulation.md has the table). The paper's contact energy then behaves as it
needs: two unpressed frames differ by noise only (E about 30), 0.1 mm of press crosses
tau = 500, a holding grasp gives E of one to three thousand. Most of E at light presses
comes from the moving dot pattern; the coloured shading takes over at deep presses.
`save_config` / `load_config` keep a config as a TOML sensor file.

Sensor frame: the dome's base centre is the origin and its apex is (0, 0, R),
so the dome bulges towards +z, the direction the finger presses. The camera
sits inside and looks along +z; image column grows with +x and image row grows
with -y (image up is +y). Pixel (row, col) of an N x N image is the dome point
above x = ((col + 0.5) / N * 2 - 1) R, y = -((row + 0.5) / N * 2 - 1) R, on the
dome where x^2 + y^2 < R^2 with z = sqrt(R^2 - x^2 - y^2); other pixels are black.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import asdict, dataclass, fields
from functools import lru_cache
from pathlib import Path

import numpy as np
import tomli_w
from scipy.ndimage import gaussian_filter
from scipy.special import ndtri

from dexfruit.files import atomic_output

_RGB = tuple[float, float, float]


@dataclass(frozen=True)
class DenseTactConfig:
    """Optics, elastomer and noise parameters of one simulated DenseTact 2.0."""

    resolution: int = 224
    """Side of the square image in pixels."""
    dome_radius: float = 0.0125
    """Radius R of the hemispherical gel dome (m)."""
    noise_std: float = 1.0
    """Camera noise per pixel and channel (grey levels); two unpressed frames then
    give E of about 30 at gain 8."""
    smoothing_sigmas_mm: tuple[float, ...] = (0.6, 1.5, 3.5)
    """Elastomer pyramid: Gaussian scales (mm) over which the gel carries a press."""
    smoothing_weights: tuple[float, ...] = (0.2, 0.35, 0.45)
    """Share of each pyramid scale in the deformed surface (normalised to sum 1);
    every scale reaches the full press depth at the deepest point."""
    shading_gain: float = 28.6
    """Tilt sensitivity of the reflective coating relative to a Lambertian one; fitted, with
    `speckle_shift_mm_per_slope` in proportion, so the holding press changes the frame as
    much as on the real sensor (docs/simulation.md)."""
    speckle_shift_mm_per_slope: float = 25.8
    """Apparent motion of the dot pattern in the image plane (mm) per unit slope
    of the smoothed surface: the gel is dragged outward around a press.
    Fitted (with `shading_gain`) to the real sensor's press, not measured."""
    light_azimuths_deg: tuple[float, ...] = (225.0, 135.0, 0.0)
    """Azimuth of each LED in the sensor frame: red lower-left, green upper-left,
    blue right (0 deg is +x, 90 deg is +y = image up)."""
    light_colours: tuple[_RGB, ...] = (
        (1.0, 0.08, 0.04),
        (0.06, 1.0, 0.1),
        (0.04, 0.12, 1.0),
    )
    """Camera RGB response to each LED (rows match `light_azimuths_deg`)."""
    light_powers: tuple[float, ...] = (0.16, 0.53, 1.0)
    """Relative radiant power of each LED (fitted: the real sensor is blue-dominant)."""
    light_ring_radius: float = 0.65
    """Radius of the LED ring as a fraction of R."""
    light_height: float = 0.25
    """Height of the LED ring above the dome base as a fraction of R."""
    light_falloff: float = 0.8
    """Exponent of the LED's fall-off with distance (2 is a point source; the
    diffusers make it softer)."""
    brightness: float = 417.0
    """Grey level of the brightest illuminated channel before speckle, vignetting and the
    illumination gradient (on the gradient's bright side the blue channel saturates)."""
    ambient: float = 15.0
    """Grey level added everywhere on the dome (stray light, black level)."""
    vignetting: float = 0.35
    """Relative brightness loss at the dome rim (quadratic in radius)."""
    illumination_gradient: float = 0.82
    """Relative brightness change per dome radius along `gradient_azimuth_deg` (real domes
    are lit unevenly, one side much brighter: the large-scale grey std)."""
    gradient_azimuth_deg: float = 0.0
    """Direction (sensor frame azimuth, as the LEDs') in which the dome gets brighter."""
    speckle_density_per_mm2: float = 4.0
    """Mean number of printed dots per mm^2 of image plane."""
    speckle_sigma_mm: float = 0.085
    """Gaussian radius of one dot (mm)."""
    speckle_contrast: float = 0.30
    """Fraction of the light a fully covered dot absorbs."""
    sensor_variation: float = 0.05
    """Relative spread of LED power between physical sensors (makes each sensor's
    background distinct)."""

    def __post_init__(self) -> None:
        if self.resolution < 8:
            raise ValueError(f"resolution must be >= 8, got {self.resolution}")
        if len(self.smoothing_sigmas_mm) != len(self.smoothing_weights):
            raise ValueError("smoothing_sigmas_mm and smoothing_weights differ in length")
        if not self.smoothing_sigmas_mm or min(self.smoothing_sigmas_mm) <= 0:
            raise ValueError("smoothing_sigmas_mm must be non-empty and positive")
        if min(self.smoothing_weights) < 0 or sum(self.smoothing_weights) <= 0:
            raise ValueError("smoothing_weights must be non-negative with a positive sum")
        n_lights = len(self.light_azimuths_deg)
        if len(self.light_colours) != n_lights or len(self.light_powers) != n_lights:
            raise ValueError("light_azimuths_deg, light_colours and light_powers differ in length")
        if any(len(colour) != 3 for colour in self.light_colours):
            raise ValueError("every light colour must be an (R, G, B) triple")
        positive = ("dome_radius", "brightness", "speckle_sigma_mm", "light_falloff")
        non_negative = (
            "noise_std",
            "shading_gain",
            "speckle_shift_mm_per_slope",
            "ambient",
            "speckle_density_per_mm2",
            "sensor_variation",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in non_negative:
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("speckle_contrast", "vignetting", "illumination_gradient"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")


def save_config(cfg: DenseTactConfig, path: str | Path) -> None:
    """Write ``cfg`` as a sensor file (TOML, one key per field), atomically."""
    with atomic_output(Path(path)) as f:
        f.write(b"# DexFruit DenseTact sensor config (dexfruit.sim.densetact.DenseTactConfig)\n")
        tomli_w.dump(asdict(cfg), f)


def load_config(path: str | Path) -> DenseTactConfig:
    """A sensor file written by `save_config` (or by hand: missing keys keep their defaults).

    Raises ValueError naming the file for unreadable TOML, unknown keys or bad values.
    """
    try:
        with open(path, "rb") as f:
            raw = tomllib.load(f)
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"{path}: not a sensor config (TOML): {error}") from None
    known = {f.name for f in fields(DenseTactConfig)}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise ValueError(f"{path}: unknown sensor config keys {unknown}; known: {sorted(known)}")
    defaults, values = DenseTactConfig(), {}
    for key, value in raw.items():
        try:
            values[key] = _field_value(value, getattr(defaults, key))
        except TypeError as error:
            raise ValueError(f"{path}: {key}: {error}") from None
    try:
        return DenseTactConfig(**values)
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from None


def _field_value(value, default):
    """A TOML value as the type of the field's default (lists become tuples)."""
    if isinstance(default, tuple):
        if not isinstance(value, list):
            raise TypeError(f"expected a list, got {value!r}")
        return tuple(_field_value(v, default[0]) for v in value)
    if isinstance(value, bool) or not isinstance(value, int | float | list):
        raise TypeError(f"expected a number or a list of numbers, got {value!r}")
    if isinstance(default, int) and not float(value).is_integer():
        raise TypeError(f"expected an integer, got {value!r}")
    return type(default)(value)


@dataclass(frozen=True)
class DomeGeometry:
    """Dome surface sampled at the pixel grid (sensor frame, metres)."""

    points: np.ndarray
    """(N, N, 3) surface point seen by each pixel; zeros off the dome."""
    normals: np.ndarray
    """(N, N, 3) outward unit normal; zeros off the dome."""
    mask: np.ndarray
    """(N, N) True where the pixel sees the dome."""


@lru_cache(maxsize=8)
def dome_geometry(cfg: DenseTactConfig) -> DomeGeometry:
    """Dome points, normals and mask for ``cfg`` (cached; arrays are read-only)."""
    n, radius = cfg.resolution, cfg.dome_radius
    centres = ((np.arange(n) + 0.5) / n * 2.0 - 1.0) * radius
    x = np.broadcast_to(centres[None, :], (n, n))
    y = np.broadcast_to(-centres[:, None], (n, n))
    rho2 = x * x + y * y
    mask = rho2 < radius * radius
    z = np.sqrt(np.where(mask, radius * radius - rho2, 0.0))
    points = np.where(mask[..., None], np.stack([x, y, z], axis=-1), 0.0)
    normals = points / radius
    for array in (points, normals, mask):
        array.flags.writeable = False
    return DomeGeometry(points=points, normals=normals, mask=mask)


def sphere_indentation(geometry: DomeGeometry, centre: np.ndarray, radius: float) -> np.ndarray:
    """Indentation map (m) of a rigid sphere overlapping the dome.

    Each dome pixel gets ``max(0, radius - |point - centre|)``: the overlap
    measured towards the sphere's centre rather than along the dome normal,
    which is exact on the line through both centres and close for the shallow
    presses a gripper makes.
    """
    distance = np.linalg.norm(geometry.points - np.asarray(centre, dtype=float), axis=-1)
    return np.where(geometry.mask, np.maximum(radius - distance, 0.0), 0.0)


@dataclass(frozen=True)
class _Scale:
    """One level of the elastomer pyramid as separable operators on a binned grid.

    ``blur[i, J]`` is the weight of bin J (``factor`` pixels) in the blurred value
    at pixel i, for a sampled, normalised Gaussian; ``slope`` is the same for the
    central difference of the blurred value. Binning wide scales keeps the
    matrix products small; the bins stay below half a sigma.
    """

    factor: int
    margin: int
    weight: float
    blur: np.ndarray
    slope: np.ndarray

    @staticmethod
    def build(n: int, sigma: float, weight: float) -> _Scale:
        factor = max(1, int(sigma // 2))
        bins = -(-n // factor)
        offsets = np.arange(n)[:, None] - np.arange(bins * factor)[None, :]
        # Cut at 3.5 sigma: the tails would only add float32 denormals, which
        # make the matrix products very slow.
        t = np.arange(-bins * factor, n + 1) / sigma
        kernel = np.where(np.abs(t) <= 3.5, np.exp(-0.5 * t * t), 0.0)
        kernel /= kernel.sum()
        derivative = np.zeros_like(kernel)
        derivative[1:-1] = 0.5 * (kernel[2:] - kernel[:-2])
        start = bins * factor
        blur = kernel[offsets + start].reshape(n, bins, factor).sum(axis=-1)
        slope = derivative[offsets + start].reshape(n, bins, factor).sum(axis=-1)
        margin = int(math.ceil(3.5 * sigma)) + factor + 1
        return _Scale(factor, margin, weight, blur.astype(np.float32), slope.astype(np.float32))


class _Model:
    """Everything `render` needs that depends on the config alone."""

    def __init__(self, cfg: DenseTactConfig) -> None:
        n, radius = cfg.resolution, cfg.dome_radius
        geometry = dome_geometry(cfg)
        self.pixel = 2.0 * radius / n
        px_per_mm = 1e-3 / self.pixel
        mask = geometry.mask

        # Elastomer pyramid as separable operators, applied to the compact
        # press by small matrix products (cheaper than an FFT, no wrap-around,
        # and they give the surface gradient directly).
        weights = np.asarray(cfg.smoothing_weights, dtype=float)
        self.scales = [
            _Scale.build(n, sigma_mm * px_per_mm, weight)
            for sigma_mm, weight in zip(
                cfg.smoothing_sigmas_mm, weights / weights.sum(), strict=True
            )
        ]
        self.margin = max(scale.margin for scale in self.scales)

        # Lights: direction from each dome point to each LED, its irradiance
        # weight, and how the cosine to the LED changes with the image-plane
        # gradient g of the indentation. The deformed normal is n + grad_s(h),
        # and on the sphere grad_s(h) = (g - x (x.g) / R^2, -z (x.g) / R^2) in
        # closed form, so cos' = (cos0 + coef . g) / |n + grad_s(h)|.
        points = geometry.points
        x, y = points[..., 0], points[..., 1]
        self.x, self.y = x.astype(np.float32), y.astype(np.float32)
        self.inv_r2 = 1.0 / radius**2
        phi = math.radians(cfg.gradient_azimuth_deg)
        lit_side = (
            1.0 + cfg.illumination_gradient * (x * math.cos(phi) + y * math.sin(phi)) / radius
        )
        vignette = (1.0 - cfg.vignetting * (x * x + y * y) / radius**2) * lit_side
        vignette = np.where(mask, vignette, 0.0)
        cos0, coef_x, coef_y, weight = [], [], [], []
        for azimuth, power in zip(cfg.light_azimuths_deg, cfg.light_powers, strict=True):
            phi = math.radians(azimuth)
            led = radius * np.array(
                [
                    cfg.light_ring_radius * math.cos(phi),
                    cfg.light_ring_radius * math.sin(phi),
                    cfg.light_height,
                ]
            )
            to_led = led - points
            distance = np.linalg.norm(to_led, axis=-1)
            unit = to_led / distance[..., None]
            e = np.sum(unit * points, axis=-1) * self.inv_r2
            cos0.append(-np.sum(unit * geometry.normals, axis=-1))
            coef_x.append(-unit[..., 0] + e * x)
            coef_y.append(-unit[..., 1] + e * y)
            weight.append(np.where(mask, power * (radius / distance) ** cfg.light_falloff, 0.0))
        self.cos0 = np.asarray(cos0, dtype=np.float32)
        self.lit0 = np.maximum(self.cos0, 0.0)
        self.coef_x = np.asarray(coef_x, dtype=np.float32)
        self.coef_y = np.asarray(coef_y, dtype=np.float32)
        self.colours = np.asarray(cfg.light_colours, dtype=np.float32)
        # Per-light irradiance on the undeformed dome, scaled so the brightest
        # channel reaches `brightness` (bar the 1 % hottest pixels near the LEDs).
        irradiance = np.asarray(weight) * self.lit0
        shading = np.einsum("kij,kc->ijc", irradiance, self.colours)
        scale = cfg.brightness / np.percentile(shading.max(axis=-1)[mask], 99.0)
        self.irradiance = (irradiance * scale * vignette).astype(np.float32)
        self.amplitude = (np.asarray(weight) * scale * vignette * cfg.shading_gain).astype(
            np.float32
        )
        self.vignette = vignette
        self.mask = mask
        self.shift = cfg.speckle_shift_mm_per_slope * 1e-3

        # Camera noise as a table lookup on random bytes: much cheaper than a
        # normal draw per pixel; 65536 quantiles reach +-4.3 sigma. The 0.5 turns
        # the later truncation to uint8 into rounding.
        quantiles = (np.arange(65536) + 0.5) / 65536
        self.noise_table = (cfg.noise_std * ndtri(quantiles) + 0.5).astype(np.float32)


@lru_cache(maxsize=8)
def _model(cfg: DenseTactConfig) -> _Model:
    return _Model(cfg)


def make_background(cfg: DenseTactConfig, rng: np.random.Generator) -> np.ndarray:
    """Undeformed frame of one physical sensor, float32 (N, N, 3) grey levels.

    Smooth coloured illumination from the three LEDs (red lower-left, green
    upper-left, blue right) with vignetting, modulated by a dense random dot
    pattern; black outside the dome. Each sensor draws its own dots and LED
    powers from ``rng``.
    """
    model = _model(cfg)
    n = cfg.resolution
    px_per_mm = 1e-3 / model.pixel
    side_mm = n / px_per_mm
    n_dots = rng.poisson(cfg.speckle_density_per_mm2 * side_mm * side_mm)
    cells = rng.integers(0, n * n, size=n_dots)
    dots = np.bincount(cells, minlength=n * n).reshape(n, n).astype(float)
    sigma_px = cfg.speckle_sigma_mm * px_per_mm
    # Dot coverage per pixel: a blurred impulse times the dot's area, so the
    # mean darkening does not depend on the resolution.
    coverage = gaussian_filter(dots, sigma_px, mode="constant") * (2.0 * math.pi * sigma_px**2)
    albedo = 1.0 - cfg.speckle_contrast * (1.0 - np.exp(-coverage))
    powers = rng.normal(1.0, cfg.sensor_variation, size=len(cfg.light_powers)).clip(0.5, 1.5)
    shading = np.einsum("kij,kc->ijc", model.irradiance * powers[:, None, None], model.colours)
    background = (cfg.ambient * model.vignette)[..., None] + shading * albedo[..., None]
    background = np.where(model.mask[..., None], np.clip(background, 0.0, 255.0), 0.0)
    return background.astype(np.float32)


def _press(image: np.ndarray, indentation: np.ndarray, model: _Model) -> None:
    """Add the shading and speckle change of ``indentation`` to ``image`` in place."""
    n = indentation.shape[0]
    rows = np.flatnonzero(indentation.any(axis=1))
    cols = np.flatnonzero(indentation.any(axis=0))
    r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    raw = indentation[r0:r1, c0:c1].astype(np.float32)
    peak_r, peak_c = np.unravel_index(np.argmax(raw), raw.shape)
    depth = raw[peak_r, peak_c]

    # Gradient of the smoothed surface, summed over the pyramid, in the box
    # where the widest scale moved it. Each scale is scaled to reach the full
    # depth at the deepest point: the gel drags its neighbourhood down with the
    # press instead of spreading the displaced volume thinly (which would make
    # light presses invisible).
    b0, b1 = max(r0 - model.margin, 0), min(r1 + model.margin, n)
    a0, a1 = max(c0 - model.margin, 0), min(c1 + model.margin, n)
    box = (slice(b0, b1), slice(a0, a1))
    d_col = np.zeros((b1 - b0, a1 - a0), dtype=np.float32)
    d_row = np.zeros_like(d_col)
    for scale in model.scales:
        f = scale.factor
        R0, C0 = r0 // f, c0 // f
        R1, C1 = -(-r1 // f), -(-c1 // f)
        patch = np.zeros(((R1 - R0) * f, (C1 - C0) * f), dtype=np.float32)
        patch[r0 - R0 * f : r1 - R0 * f, c0 - C0 * f : c1 - C0 * f] = raw
        binned = patch.reshape(R1 - R0, f, C1 - C0, f).mean(axis=(1, 3))
        peak = scale.blur[r0 + peak_r, R0:R1] @ binned @ scale.blur[c0 + peak_c, C0:C1]
        gain = np.float32(scale.weight * depth / peak)
        o0, o1 = max(r0 - scale.margin, b0), min(r1 + scale.margin, b1)
        p0, p1 = max(c0 - scale.margin, a0), min(c1 + scale.margin, a1)
        along_rows = (gain * scale.blur[o0:o1, R0:R1]) @ binned
        across_rows = (gain * scale.slope[o0:o1, R0:R1]) @ binned
        d_col[o0 - b0 : o1 - b0, p0 - a0 : p1 - a0] += along_rows @ scale.slope[p0:p1, C0:C1].T
        d_row[o0 - b0 : o1 - b0, p0 - a0 : p1 - a0] += across_rows @ scale.blur[p0:p1, C0:C1].T
    hx = d_col / np.float32(model.pixel)
    hy = d_row / np.float32(-model.pixel)

    # Deformed normal n' = n + grad_s(h) (tangential); Lambert cosine to each LED.
    x, y = model.x[box], model.y[box]
    s = x * hx + y * hy
    inv_norm = 1.0 / np.sqrt(1.0 + hx * hx + hy * hy - s * s * np.float32(model.inv_r2))
    change = np.empty((len(model.colours),) + hx.shape, dtype=np.float32)
    for k in range(len(model.colours)):
        cos = model.cos0[k][box] + model.coef_x[k][box] * hx + model.coef_y[k][box] * hy
        cos *= inv_norm
        np.maximum(cos, 0.0, out=cos)
        cos -= model.lit0[k][box]
        change[k] = cos * model.amplitude[k][box]
    # Channel-first from here on: per-pixel factors then broadcast cheaply.
    shading = (model.colours.T @ change.reshape(len(change), -1)).reshape((3,) + hx.shape)

    # The dot pattern is dragged away from the press, u = -L grad(h): resample
    # the background bilinearly at x - u (u in pixels; image rows grow with -y).
    # The rim stays put: a pixel whose source would leave the dome keeps its own.
    shift = np.float32(model.shift / model.pixel)
    src_r = np.arange(b0, b1, dtype=np.float32)[:, None] - shift * hy
    src_c = np.arange(a0, a1, dtype=np.float32)[None, :] + shift * hx
    np.clip(src_r, 0.0, n - 1.001, out=src_r)
    np.clip(src_c, 0.0, n - 1.001, out=src_c)
    fr, fc = np.floor(src_r), np.floor(src_c)
    index = fr.astype(np.intp) * n + fc.astype(np.intp)
    fr = np.subtract(src_r, fr, out=fr)
    fc = np.subtract(src_c, fc, out=fc)
    on_dome = np.take(model.mask.ravel(), index) & model.mask[box]
    planes = image.transpose(2, 0, 1).reshape(3, n * n)  # a copy: image changes below
    top, right = np.take(planes, index, axis=1), np.take(planes, index + 1, axis=1)
    right -= top
    right *= fc
    top += right
    bottom, right = np.take(planes, index + n, axis=1), np.take(planes, index + n + 1, axis=1)
    right -= bottom
    right *= fc
    bottom += right
    bottom -= top
    bottom *= fr
    top += bottom
    warped = np.where(on_dome, top, image[box].transpose(2, 0, 1))
    warped += shading
    image[box] = warped.transpose(1, 2, 0)


def _render(
    model: _Model,
    background: np.ndarray,
    indentation: np.ndarray | None,
    rng: np.random.Generator,
) -> np.ndarray:
    image = np.array(background, dtype=np.float32)
    if indentation is not None and indentation.any():
        _press(image, indentation, model)
    noise = np.frombuffer(rng.bytes(2 * image.size), dtype=np.uint16)
    image += np.take(model.noise_table, noise).reshape(image.shape)
    np.clip(image, 0.0, 255.0, out=image)
    return image.astype(np.uint8)


def render(
    background: np.ndarray,
    indentation: np.ndarray,
    cfg: DenseTactConfig,
    rng: np.random.Generator,
) -> np.ndarray:
    """One camera frame, uint8 (N, N, 3), of the dome pressed in by ``indentation``.

    background: (N, N, 3) from `make_background`; indentation: (N, N) metres >= 0
    that the gel at each dome pixel is pushed inward along the dome normal. An
    all-zero indentation costs only the noise, and such frames (the simulator's
    references) differ from each other by noise alone.
    """
    n = cfg.resolution
    background, indentation = np.asarray(background), np.asarray(indentation)
    if background.shape != (n, n, 3):
        raise ValueError(f"background must have shape {(n, n, 3)}, got {background.shape}")
    if indentation.shape != (n, n):
        raise ValueError(f"indentation must have shape {(n, n)}, got {indentation.shape}")
    if not np.all(indentation >= 0.0):
        raise ValueError("indentation must be finite and >= 0 (metres pushed inward)")
    return _render(_model(cfg), background, indentation, rng)


class DenseTactSensor:
    """One physical sensor: its config, geometry, own background and noise stream.

    The simulator's handle on a finger; ``rng`` (a Generator or a seed) draws the
    background first and then the noise of every frame, so a seed fixes both.
    """

    def __init__(
        self,
        cfg: DenseTactConfig | None = None,
        rng: np.random.Generator | int | None = None,
    ) -> None:
        self.cfg = cfg if cfg is not None else DenseTactConfig()
        self.rng = np.random.default_rng(rng)
        self.geometry = dome_geometry(self.cfg)
        self.background = make_background(self.cfg, self.rng)
        self._model = _model(self.cfg)

    def reference_frame(self) -> np.ndarray:
        """An unpressed frame (what the policy's difference images are taken against)."""
        return _render(self._model, self.background, None, self.rng)

    def frame(self, indentation: np.ndarray) -> np.ndarray:
        """A frame pressed in by ``indentation`` (see `render`)."""
        return render(self.background, indentation, self.cfg, self.rng)
