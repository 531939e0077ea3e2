"""The damage law: thresholds, monotonic growth with squeeze, accumulation, impacts."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from dexfruit.sim import damage as dmg
from dexfruit.sim.catalogue import FRUIT_KINDS, load_catalogue

CAT = load_catalogue()
# A ring of patches on a sphere of radius 15 mm around the contact point (0, 15 mm, 0).
_rng = np.random.default_rng(0)
_dirs = _rng.normal(size=(3000, 3))
PATCHES = 0.015 * _dirs / np.linalg.norm(_dirs, axis=1, keepdims=True)
AREAS = np.full(len(PATCHES), 4 * np.pi * 0.015**2 / len(PATCHES))
CONTACT = np.array([0.0, 0.015, 0.0])
R_EFF = 1 / (1 / 0.0125 + 1 / 0.015)


def squeeze(kind: str, force: float, seconds: float = 2.0, state=None) -> dmg.DamageState:
    spec = CAT.fruit(kind)
    state = state or dmg.DamageState.fresh(len(PATCHES))
    pressure = dmg.patch_pressure(PATCHES, CONTACT, force, R_EFF, spec.contact_modulus_kpa * 1e3)
    for _ in range(int(seconds / 0.01)):
        state = dmg.apply_contact(state, pressure, spec, 0.01)
    return state


def force_at_pressure(kind: str, pressure_kpa: float) -> float:
    """Invert the Hertz peak pressure: p0 ~ F^(1/3)."""
    spec = CAT.fruit(kind)
    _, p1 = dmg.hertz_patch(1.0, R_EFF, spec.contact_modulus_kpa * 1e3)
    return (pressure_kpa * 1e3 / p1) ** 3


def test_hertz_pressure_grows_with_force():
    _, p_low = dmg.hertz_patch(0.2, R_EFF, 150e3)
    _, p_high = dmg.hertz_patch(2.0, R_EFF, 150e3)
    assert np.isclose(p_high / p_low, 10 ** (1 / 3))


def test_no_damage_or_softening_below_the_plastic_threshold():
    for kind in FRUIT_KINDS:
        force = 0.95 * force_at_pressure(kind, CAT.fruit(kind).plastic_pressure_kpa)
        state = squeeze(kind, force, seconds=10.0)
        assert state.damage.max() == 0.0 and state.softening.max() == 0.0


def test_plastic_phase_softens_without_bruising():
    for kind in FRUIT_KINDS:
        spec = CAT.fruit(kind)
        mid = 0.5 * (spec.plastic_pressure_kpa + spec.bruise_pressure_kpa)
        state = squeeze(kind, force_at_pressure(kind, mid))
        assert state.softening.max() > 0.0
        assert state.damage.max() == 0.0


@settings(max_examples=25, deadline=None)
@given(st.sampled_from(FRUIT_KINDS), st.floats(0.05, 8.0), st.floats(1.05, 3.0))
def test_damage_grows_monotonically_with_squeeze_force(kind, force, factor):
    low = squeeze(kind, force)
    high = squeeze(kind, force * factor)
    assert np.all(high.damage >= low.damage)
    assert high.bruised_fraction(AREAS) >= low.bruised_fraction(AREAS)


def test_damage_accumulates_across_grasps():
    force = 3.0 * force_at_pressure("strawberry", CAT.fruit("strawberry").bruise_pressure_kpa)
    once = squeeze("strawberry", force, seconds=0.3)
    twice = squeeze("strawberry", force, seconds=0.3, state=once)
    assert twice.damage.sum() > once.damage.sum() > 0.0


def test_impact_damages_only_above_threshold_speed():
    spec = CAT.fruit("strawberry")
    fresh = dmg.DamageState.fresh(len(PATCHES))
    slow = dmg.apply_impact(fresh, PATCHES, CONTACT, 0.9 * spec.impact_speed_threshold, spec, 0.01)
    fast = dmg.apply_impact(fresh, PATCHES, CONTACT, 2.0 * spec.impact_speed_threshold, spec, 0.01)
    assert slow.damage.max() == 0.0
    assert fast.damage.max() > 0.0
    far = np.linalg.norm(PATCHES - CONTACT, axis=1) > 0.01
    assert fast.damage[far].max() == 0.0


def test_local_stiffness_falls_with_damage():
    spec = CAT.fruit("strawberry")
    weights = np.full((1, len(PATCHES)), 1.0 / len(PATCHES))
    fresh = dmg.DamageState.fresh(len(PATCHES))
    hurt = dmg.DamageState(np.full(len(PATCHES), 0.5), np.full(len(PATCHES), 0.5))
    assert dmg.local_stiffness(fresh, weights, spec)[0] == spec.stiffness_n_per_mm
    assert dmg.local_stiffness(hurt, weights, spec)[0] < spec.stiffness_n_per_mm
