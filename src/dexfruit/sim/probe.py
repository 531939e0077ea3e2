"""The stiffness probe of the paper (Section IV-C), applied to a simulated fruit.

The apparatus: a circular indenter pushes 1.25 mm into the fruit along the
surface normal at four equally spaced points around its circumference; an F/T
sensor reads the force; k = F / d per point, and % stiffness = 100 k_after / k_before
of the four-point mean. Here the indenter presses the same contact law the
simulator's fingertips press (catalogue stiffness, lowered by local damage and
softening), so the probe reads exactly the fruit the gripper handled.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dexfruit.sim.catalogue import FruitSpec
from dexfruit.sim.damage import DamageState, local_stiffness
from dexfruit.sim.fruit_geometry import FruitGeometry, patch_neighbourhood_weights

PROBE_DEPTH_MM = 1.25
PROBE_POINTS = 4
PROBE_CSV_COLUMNS = ("point", "angle_deg", "displacement_mm", "force_n")
"""A probe recording, real or simulated: one row per reading (a rig's force/torque sensor
gives many per point as the indenter goes in; the simulator one per point, at the probe
depth). `dexfruit stiffness` reads it."""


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


def write_probe_csv(
    result: ProbeResult, path: str | Path, depth_mm: float = PROBE_DEPTH_MM
) -> Path:
    """``result`` as a probe recording (`PROBE_CSV_COLUMNS`): the format a real rig's
    readings are given to `dexfruit stiffness` in."""
    from dexfruit.files import atomic_output

    path = Path(path)
    with atomic_output(path) as f:
        rows = [",".join(PROBE_CSV_COLUMNS)]
        for i, (angle, force) in enumerate(zip(result.angles_deg, result.forces_n, strict=True)):
            rows.append(f"{i},{angle:.1f},{depth_mm},{force:.6g}")
        f.write(("\n".join(rows) + "\n").encode())
    return path


def read_probe_csv(path: str | Path) -> ProbeResult:
    """A probe recording (`PROBE_CSV_COLUMNS`; ``angle_deg`` may be left out) as a
    `ProbeResult`: k per point is the least-squares slope of force on displacement through
    the origin (F / d for a single reading, the paper's k at 1.25 mm)."""
    path = Path(path)
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        needed = {"point", "displacement_mm", "force_n"}
        missing = needed - set(reader.fieldnames or ())
        if missing:
            raise ValueError(
                f"{path} lacks the columns {sorted(missing)}; a probe recording has "
                f"{', '.join(PROBE_CSV_COLUMNS)} (angle_deg optional)"
            )
        readings: dict[str, list[tuple[float, float, float]]] = {}
        for line, row in enumerate(reader, start=2):
            try:
                d, force = float(row["displacement_mm"]), float(row["force_n"])
                angle = float(row.get("angle_deg") or "nan")
            except ValueError as error:
                raise ValueError(f"{path}, line {line}: {error}") from None
            if not (np.isfinite(d) and np.isfinite(force)) or d < 0:
                raise ValueError(
                    f"{path}, line {line}: displacement and force must be finite, d >= 0"
                )
            readings.setdefault(row["point"], []).append((d, force, angle))
    if not readings:
        raise ValueError(f"{path} holds no readings")
    angles, forces, ks = [], [], []
    for point, values in readings.items():
        d, force, angle = (np.array(v) for v in zip(*values, strict=True))
        if not np.any(d > 0):
            raise ValueError(f"{path}: point {point} has no reading past contact (d > 0)")
        k = float(np.sum(d * force) / np.sum(d * d))
        angles.append(float(angle[0]))
        forces.append(float(force[np.argmax(d)]))
        ks.append(k)
    return ProbeResult(tuple(angles), tuple(forces), tuple(ks))
