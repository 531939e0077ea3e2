"""Fruit damage: per-patch bruising and softening, and the contact law it changes.

State and step functions are kept apart (as MuJoCo keeps mjModel and mjData):
`DamageState` is plain data that can be saved and carried from one episode to the
next; `apply_contact` and `apply_impact` return updated copies.

Model (docs/simulation.md): under each fingertip the normal force F spreads over a
Hertz contact patch of radius a = (3 F R / 4 E*)^(1/3) with peak pressure
p0 = 3 F / (2 pi a^2) and profile p(r) = p0 sqrt(1 - r^2/a^2). Above the plastic
pressure the tissue softens (T grows), above the bruise pressure it is damaged
(D grows, visibly where the fruit shows bruises). Both lower the local contact
stiffness, which the probe reads and the simulator's contacts use.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from dexfruit.sim.catalogue import FruitSpec

#: Damage at which a patch counts as bruised in the bruised-surface fraction. It is
#: where the painted bruise colour is about half way to its full strength.
BRUISED_AT = 0.3


@dataclass(frozen=True)
class DamageState:
    """Per-patch damage D and softening T, both in [0, 1] (patch order of the geometry)."""

    damage: np.ndarray
    softening: np.ndarray

    @staticmethod
    def fresh(n_patches: int) -> DamageState:
        return DamageState(np.zeros(n_patches), np.zeros(n_patches))

    def bruised_fraction(self, patch_areas: np.ndarray) -> float:
        """Share of the surface area whose damage reaches BRUISED_AT (0-1)."""
        bruised = self.damage >= BRUISED_AT
        return float(patch_areas[bruised].sum() / patch_areas.sum())

    def to_dict(self) -> dict[str, list[float]]:
        return {"damage": self.damage.tolist(), "softening": self.softening.tolist()}


def hertz_patch(force: float, radius_eff: float, modulus_pa: float) -> tuple[float, float]:
    """Contact radius a (m) and peak pressure p0 (Pa) of a Hertz sphere contact."""
    if force <= 0.0:
        return 0.0, 0.0
    a = (3.0 * force * radius_eff / (4.0 * modulus_pa)) ** (1.0 / 3.0)
    return a, 3.0 * force / (2.0 * np.pi * a * a)


def patch_pressure(
    patch_positions: np.ndarray,
    contact_point: np.ndarray,
    force: float,
    radius_eff: float,
    modulus_pa: float,
    min_pressure: float = 0.0,
) -> np.ndarray:
    """Hertz pressure (Pa) on every patch for one contact (body-frame positions).

    Returns zeros when even the peak pressure is below `min_pressure`.
    """
    a, p0 = hertz_patch(force, radius_eff, modulus_pa)
    if a == 0.0:
        return np.zeros(len(patch_positions))
    if p0 < min_pressure:  # nothing on this patch can reach a threshold: skip the work
        return np.zeros(len(patch_positions))
    r2 = np.sum((patch_positions - contact_point) ** 2, axis=1) / (a * a)
    return p0 * np.sqrt(np.clip(1.0 - r2, 0.0, None))


def apply_contact(
    state: DamageState,
    pressure: np.ndarray,
    spec: FruitSpec,
    dt: float,
) -> DamageState:
    """Grow softening and damage for `dt` seconds under the given patch pressures (Pa)."""
    over_plastic = np.clip(pressure / (spec.plastic_pressure_kpa * 1e3) - 1.0, 0.0, None)
    over_bruise = np.clip(pressure / (spec.bruise_pressure_kpa * 1e3) - 1.0, 0.0, None)
    if not over_plastic.any():
        return state
    damage = np.minimum(1.0, state.damage + spec.damage_rate * over_bruise * dt)
    softening = np.minimum(1.0, state.softening + spec.softening_rate * over_plastic * dt)
    return replace(state, damage=damage, softening=np.maximum(softening, damage))


def apply_impact(
    state: DamageState,
    patch_positions: np.ndarray,
    contact_point: np.ndarray,
    normal_speed: float,
    spec: FruitSpec,
    radius: float,
) -> DamageState:
    """Damage the patches within `radius` of an impact faster than the fruit's threshold."""
    over = normal_speed / spec.impact_speed_threshold - 1.0
    if over <= 0.0:
        return state
    dist = np.linalg.norm(patch_positions - contact_point, axis=1)
    weight = np.clip(1.0 - dist / radius, 0.0, None)
    damage = np.minimum(1.0, state.damage + spec.impact_damage * over * weight)
    return replace(state, damage=damage, softening=np.maximum(state.softening, damage))


def local_stiffness(
    state: DamageState,
    neighbourhood_weights: np.ndarray,
    spec: FruitSpec,
) -> np.ndarray:
    """Contact stiffness (N/mm) at query points, from weights (K, P) over the patches."""
    harm = neighbourhood_weights @ np.maximum(state.damage, state.softening)
    return spec.stiffness_n_per_mm * (1.0 - spec.stiffness_loss * harm)
