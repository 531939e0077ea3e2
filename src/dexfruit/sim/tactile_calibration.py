"""Fit the DenseTact synthesis to a real sensor from one undeformed and one pressed frame.

Every real DenseTact differs (gel, LEDs, camera), so, as Taxim-style simulators do, the
synthesis is calibrated from a handful of the user's own frames. The fit is indirect: it
renders candidate frames and moves one knob at a time until the rendered frame's
statistics (`dexfruit.tactile.statistics`) equal the real frame's, each knob against the
statistic it drives most (a few passes, as they interact):

- LED powers and brightness -> mean R, G, B (multiplicative updates; the sensor's LEDs are
  near-pure red, green and blue, so each power drives its own channel);
- illumination gradient -> grey std (one side of a real dome is much brighter);
- dot radius -> speckle half-width; dot contrast -> texture std;
- shading gain and dot drag together (one factor, their ratio kept) -> mean change of the
  press; camera noise -> the pair's pixel-scale noise.

The pressed frame is taken to show `holding_press` (a 15 mm-radius sphere 0.3 mm into the
apex, the depth a medium strawberry's hold presses the gel), so give a light holding press
of a fruit-sized object. Candidates are rendered at the real frame's resolution with no
sensor-to-sensor spread, from fixed seeds, so the fit is deterministic.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from tqdm import tqdm

from dexfruit.sim.densetact import (
    DenseTactConfig,
    DenseTactSensor,
    dome_geometry,
    sphere_indentation,
)
from dexfruit.tactile.statistics import (
    ChangeStatistics,
    FrameStatistics,
    change_statistics,
    frame_statistics,
)

HOLD_PRESS_RADIUS = 0.015
"""Radius (m) of the sphere of `holding_press`: a fruit-sized indenter."""
HOLD_PRESS_DEPTH = 0.3e-3
"""Depth (m) of `holding_press`: a medium strawberry's hold presses the gel 0.32 mm
(median over lift and carry, the expert on seed 1; 0.19 mm small, 0.38 mm large)."""
NOISE_FLOOR = 0.3
"""Least camera noise (grey levels) the fit returns: below about 1, one pair cannot tell the
noise from the press's own dot motion, so weaker noise comes back as this floor."""
PASSES = 3
"""Rounds over all knobs: they interact (brighter LEDs make the dots' texture stronger)."""


def holding_press(cfg: DenseTactConfig) -> np.ndarray:
    """Indentation map of the documented holding-grasp-sized press (see `HOLD_PRESS_*`)."""
    geometry = dome_geometry(cfg)
    centre = np.array([0.0, 0.0, cfg.dome_radius + HOLD_PRESS_RADIUS - HOLD_PRESS_DEPTH])
    return sphere_indentation(geometry, centre, HOLD_PRESS_RADIUS)


def render_pair(cfg: DenseTactConfig, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """An undeformed frame and the `holding_press` frame of one sensor (uint8 (N, N, 3))."""
    sensor = DenseTactSensor(cfg, rng=seed)
    return sensor.reference_frame(), sensor.frame(holding_press(cfg))


@dataclass(frozen=True)
class Calibration:
    """A fitted sensor config and how close its synthesis comes to the target frames."""

    config: DenseTactConfig
    target: FrameStatistics
    fitted: FrameStatistics
    target_change: ChangeStatistics
    fitted_change: ChangeStatistics

    def report(self) -> dict:
        """Target, fitted and relative error per statistic (for printing or JSON)."""
        rows = {}
        pairs = [(self.target.as_dict(), self.fitted.as_dict())]
        pairs.append((self.target_change.as_dict(), self.fitted_change.as_dict()))
        for target, fitted in pairs:
            for key, value in target.items():
                if key == "mean_rgb":
                    for channel, t, f in zip("RGB", value, fitted[key], strict=True):
                        rows[f"mean_{channel}"] = _row(t, f)
                else:
                    rows[key] = _row(value, fitted[key])
        return rows


def _row(target: float, fitted: float) -> dict:
    return {"target": target, "fitted": fitted, "error": fitted - target}


def _bisect(
    measure: Callable[[float], float], target: float, low: float, high: float, steps: int = 12
) -> float:
    """The knob value in [low, high] (geometric) where ``measure`` meets ``target``.

    ``measure`` may rise or fall with the knob; a target outside the range ends at the
    nearer bound, and the report then shows the gap left.
    """
    rising = measure(high) > measure(low)
    for _ in range(steps):
        mid = float(np.sqrt(low * high))
        if (measure(mid) < target) == rising:
            low = mid
        else:
            high = mid
    return float(np.sqrt(low * high))


def fit(
    target: FrameStatistics,
    target_change: ChangeStatistics,
    resolution: int,
    start: DenseTactConfig | None = None,
    seed: int = 0,
    progress: bool = False,
) -> Calibration:
    """A config whose synthesis at ``resolution`` px matches the target statistics."""
    cfg = replace(start or DenseTactConfig(), resolution=resolution, sensor_variation=0.0)

    def stats(c: DenseTactConfig) -> tuple[FrameStatistics, ChangeStatistics]:
        reference, pressed = render_pair(c, seed)
        return frame_statistics(reference), change_statistics(pressed, reference)

    def knob(name: str, statistic: Callable, goal: float, low: float, high: float) -> None:
        nonlocal cfg
        value = _bisect(lambda v: statistic(stats(replace(cfg, **{name: v}))), goal, low, high)
        cfg = replace(cfg, **{name: value})

    def press_scale(scale: float) -> DenseTactConfig:
        return replace(
            cfg,
            shading_gain=cfg.shading_gain * scale,
            speckle_shift_mm_per_slope=cfg.speckle_shift_mm_per_slope * scale,
        )

    def half_width_edge(offset: float) -> float:
        # The half-width is a whole number of pixels: the fit takes the middle of the dot
        # radii that give it (between the two edges where it flips), not an edge.
        return _bisect(
            lambda v: stats(replace(cfg, speckle_sigma_mm=v))[0].speckle_half_width,
            target.speckle_half_width + offset,
            0.02,
            0.6,
        )

    target_rgb = np.asarray(target.mean_rgb)
    for _ in tqdm(range(PASSES), desc="fitting the synthesis", unit="pass", disable=not progress):
        for _ in range(4):  # colour: near-diagonal, so a few multiplicative steps converge
            mean = np.asarray(stats(cfg)[0].mean_rgb)
            channel = np.argmax(np.asarray(cfg.light_colours), axis=1)
            powers = np.asarray(cfg.light_powers) * (target_rgb / np.maximum(mean, 1.0))[channel]
            cfg = replace(
                cfg,
                light_powers=tuple(float(p) for p in powers / powers.max()),
                brightness=cfg.brightness * float(target_rgb.mean() / max(mean.mean(), 1.0)),
            )
        knob("illumination_gradient", lambda s: s[0].grey_std, target.grey_std, 1e-3, 1.0)
        edges = [half_width_edge(offset) for offset in (-0.5, 0.5)]
        cfg = replace(cfg, speckle_sigma_mm=float(np.sqrt(edges[0] * edges[1])))
        knob("speckle_contrast", lambda s: s[0].texture_std, target.texture_std, 0.01, 1.0)
        scale = _bisect(
            lambda v: stats(press_scale(v))[1].mean_change, target_change.mean_change, 0.05, 20.0
        )
        cfg = press_scale(scale)
        knob("noise_std", lambda s: s[1].noise, target_change.noise, NOISE_FLOOR, 10.0)
    fitted, fitted_change = stats(cfg)
    return Calibration(
        replace(cfg, sensor_variation=DenseTactConfig().sensor_variation),
        target,
        fitted,
        target_change,
        fitted_change,
    )


def calibrate(
    reference: np.ndarray,
    pressed: np.ndarray,
    start: DenseTactConfig | None = None,
    progress: bool = False,
) -> Calibration:
    """Fit the synthesis to a real undeformed frame and a real holding-press frame."""
    return fit(
        frame_statistics(reference),
        change_statistics(pressed, reference),
        resolution=reference.shape[0],
        start=start,
        progress=progress,
    )
