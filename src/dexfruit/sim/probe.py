"""The stiffness probe of the paper (Section IV-C), applied to a simulated fruit.

The apparatus: a circular indenter pushes 1.25 mm into the fruit along the
surface normal at four equally spaced points around its circumference; an F/T
sensor reads the force; k = F / d per point, and % stiffness = 100 k_after / k_before
of the four-point mean. Here the indenter presses the same contact law the
simulator's fingertips press (catalogue stiffness, lowered by local damage and
softening), so the probe reads exactly the fruit the gripper handled.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dexfruit.sim.catalogue import FruitSpec
from dexfruit.sim.damage import DamageState, local_stiffness
from dexfruit.sim.fruit_geometry import FruitGeometry, patch_neighbourhood_weights

PROBE_DEPTH_MM = 1.25
PROBE_POINTS = 4


@dataclass(frozen=True)
class ProbeResult:
    """Forces (N) and spring constants (N/mm) at the probe points, and their mean."""

    angles_deg: tuple[float, ...]
    forces_n: tuple[float, ...]
    spring_constants: tuple[float, ...]

    @property
    def mean_spring_constant(self) -> float:
        return float(np.mean(self.spring_constants))


def widest_z(geometry: FruitGeometry) -> float:
    """Height (body frame) of the fruit's widest horizontal section: where it is gripped."""
    v = geometry.vertices
    return float(v[np.argmax(np.hypot(v[:, 0], v[:, 1])), 2])


def probe_points(geometry: FruitGeometry, n: int = PROBE_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """Surface points around the fruit's widest circumference (body frame) and their angles."""
    angles = np.arange(n) * 2.0 * np.pi / n
    z = widest_z(geometry)
    directions = np.stack([np.cos(angles), np.sin(angles), np.full(n, 0.0)], axis=1)
    directions[:, 2] = z / max(0.5 * geometry.width, 1e-9)
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    return directions * geometry.radius(directions)[:, None], np.degrees(angles)


def measure_stiffness(
    geometry: FruitGeometry, spec: FruitSpec, state: DamageState, depth_mm: float = PROBE_DEPTH_MM
) -> ProbeResult:
    """Press `depth_mm` at the four circumference points and read force and k."""
    points, angles = probe_points(geometry)
    weights = patch_neighbourhood_weights(geometry, points, spec.damage_spread)
    k = local_stiffness(state, weights, spec)
    forces = k * depth_mm
    return ProbeResult(
        angles_deg=tuple(float(a) for a in angles),
        forces_n=tuple(float(f) for f in forces),
        spring_constants=tuple(float(v) for v in k),
    )


def stiffness_pct(before: ProbeResult, after: ProbeResult) -> float:
    """The paper's % stiffness: share of the pre-handling spring constant kept."""
    return 100.0 * after.mean_spring_constant / before.mean_spring_constant
