"""Grasp physics end to end: compliance, tactile contact, the two scripted grasps, the probe.

Every fruit kind and size in the catalogue is discovered and run (style: tests that
discover their inputs), at small image sizes to keep the suite quick.
"""

import numpy as np
import pytest

from dexfruit.evaluation.rollout import (
    FAILURES,
    RolloutConfig,
    failure_kind,
    run_rollouts,
    success_interval,
)
from dexfruit.rotations import matrix_to_rot6d
from dexfruit.sim.catalogue import load_catalogue
from dexfruit.sim.damage import DamageState
from dexfruit.sim.env import PickPlaceEnv
from dexfruit.sim.probe import probe_points, stiffness_pct
from dexfruit.sim.scene import series_stiffness
from dexfruit.sim.world import TOP_DOWN
from dexfruit.tactile import TAU

CAT = load_catalogue()
ALL_SIZES = [(kind, size) for kind, spec in CAT.fruits.items() for size in spec.sizes]
SMALL = dict(image_size=32, tactile_size=48)


def rollout(controller, kind, size, episodes=1, seed=0, **kw):
    config = RolloutConfig(
        controller=controller,
        fruit=kind,
        size=size,
        episodes=episodes,
        seed=seed,
        image_size=32,
        tactile_size=48,
        **kw,
    )
    return run_rollouts(config, progress=False)


def squeeze_env(kind, size, extra_closure_mm):
    """Grip the fruit on its pedestal: close until both domes touch, then squeeze further."""
    env = PickPlaceEnv(fruit=kind, size=size, randomize_start=False, **SMALL)
    obs, info = env.reset(seed=0)
    grasp = info["grasp_point"]
    rot = matrix_to_rot6d(TOP_DOWN)
    for target in (grasp + [0, 0, 0.06], grasp):
        for _ in range(15):
            obs, *_, info = env.step(np.r_[target, rot, 0.0])
    opening = env.instance.width + 0.004
    while info["contact_force"].min() == 0.0:
        opening -= 0.0002
        obs, *_, info = env.step(np.r_[grasp, rot, 1.0 - opening / CAT.gripper.max_opening])
    closure = 1.0 - (opening - 2e-3 * extra_closure_mm) / CAT.gripper.max_opening
    for _ in range(15):
        obs, *_, info = env.step(np.r_[grasp, rot, closure])
    return env, obs, info


def test_fingertip_compliance_matches_the_catalogue():
    """Force / penetration of a static squeeze = fruit and gel springs in series."""
    spec = CAT.fruit("tomato")
    env, _, info = squeeze_env("tomato", "medium", 1.5)
    w = env.world
    expected = series_stiffness(spec.stiffness_n_per_mm, CAT.sensor.gel_stiffness_n_per_mm)
    depths = [
        -w.data.contact[i].dist
        for i in range(w.data.ncon)
        if w.handles.fruit_geom in (w.data.contact[i].geom1, w.data.contact[i].geom2)
        and w.handles.dome_geoms[0] in (w.data.contact[i].geom1, w.data.contact[i].geom2)
    ]
    measured = info["contact_force"][0] / (1e3 * max(depths))
    assert measured == pytest.approx(expected, rel=0.15)
    env.close()


def test_squeezing_harder_presses_deeper_and_reads_higher_tactile_energy():
    forces, energies = [], []
    # Command mm past first contact; the compliant jaw servo turns them into force.
    for extra in (3.0, 9.0, 18.0):
        env, _, info = squeeze_env("strawberry", "medium", extra)
        forces.append(info["contact_force"].mean())
        energies.append(info["tactile_energy"].min())
        env.close()
    assert forces[0] < forces[1] < forces[2]
    assert energies[0] < energies[1] < energies[2]
    assert energies[0] >= TAU


@pytest.mark.parametrize("kind,size", ALL_SIZES)
def test_tactile_grasp_places_every_fruit_without_bruising(kind, size):
    report = rollout("scripted", kind, size)
    assert report["success_rate"] == 1.0, report
    assert report["bruise_pct"] < 0.5
    assert report["stiffness_pct"] > 95.0


def test_fixed_width_grasp_drops_small_and_squeezes_large_strawberries_harder():
    small = rollout("scripted-fixed", "strawberry", "small")
    large = rollout("scripted-fixed", "strawberry", "large")
    tactile_large = rollout("scripted", "strawberry", "large")
    assert small["success_rate"] == 0.0
    # The jaw closes to an average width, short of touching a small fruit: it is never
    # picked up (or slips out at lift-off and falls), and the report says so.
    assert small["failures"]["missed grasp"] + small["failures"]["dropped in transit"] == 1
    assert sum(tactile_large["failures"].values()) == 0
    # The compliant jaw turns the large berry's extra width into extra force, not a crush.
    assert large["hold_force_n"] > 1.2 * tactile_large["hold_force_n"]
    assert large["stiffness_pct"] < tactile_large["stiffness_pct"]
    assert tactile_large["bruise_pct"] == 0.0


@pytest.mark.parametrize(
    "success,dropped,lifted,held,kind",
    [
        (True, False, True, False, None),
        (False, True, False, False, "knocked off"),
        (False, True, True, False, "dropped in transit"),
        (False, False, False, True, "missed grasp"),
        (False, False, True, True, "not released"),
        (False, False, True, False, "not placed"),
    ],
)
def test_failures_are_classified_by_where_the_task_went_wrong(success, dropped, lifted, held, kind):
    assert failure_kind(success, dropped, lifted, held) == kind
    assert kind is None or kind in FAILURES


def test_success_interval_brackets_the_rate_and_narrows_with_trials():
    low, high = success_interval(21, 24)
    assert low < 21 / 24 < high and 0.6 < low < 0.75 and high < 0.97
    assert success_interval(24, 24)[1] == pytest.approx(1.0) and success_interval(24, 24)[0] < 1
    assert success_interval(0, 24)[0] == pytest.approx(0.0)
    wide, narrow = success_interval(9, 12), success_interval(90, 120)
    assert narrow[1] - narrow[0] < wide[1] - wide[0]


def test_damage_carries_over_and_accumulates_on_the_same_fruit():
    one = rollout("scripted-fixed", "strawberry", "large", episodes=1, same_fruit=True)
    three = rollout("scripted-fixed", "strawberry", "large", episodes=3, same_fruit=True)
    assert three["stiffness_pct"] < one["stiffness_pct"] < 100.0


def test_probe_reads_full_stiffness_on_a_fresh_fruit_and_less_after_a_crush():
    env, _, _ = squeeze_env("strawberry", "large", 0.0)
    fresh = env.probe()
    assert fresh.mean_spring_constant == pytest.approx(CAT.fruit("strawberry").stiffness_n_per_mm)
    assert len(fresh.spring_constants) == 4
    assert np.allclose(fresh.forces_n, np.array(fresh.spring_constants) * 1.25)
    env.close()
    env, _, _ = squeeze_env("strawberry", "large", 16.0)
    crushed = env.probe()
    assert crushed.mean_spring_constant < 0.995 * fresh.mean_spring_constant
    assert stiffness_pct(fresh, crushed) < 99.5
    env.close()


def test_probe_reads_damage_where_it_presses():
    env = PickPlaceEnv(fruit="tomato", size="medium", **SMALL)
    env.reset(seed=1)
    points, _ = probe_points(env.world.geometry)
    near = np.linalg.norm(env.world.geometry.patch_positions - points[0], axis=1) < 0.006
    damage = np.where(near, 1.0, 0.0)
    env.world.state.damage = DamageState(damage, damage.copy())
    k = env.probe().spring_constants
    assert k[0] < 0.7 * CAT.fruit("tomato").stiffness_n_per_mm
    assert k[2] == pytest.approx(CAT.fruit("tomato").stiffness_n_per_mm)
    env.close()


def test_a_restored_snapshot_replays_the_episode_exactly():
    """The world's episode state is one value: after `restore` the same commands give the
    same observations and damage again, sensor noise included."""
    env, obs, info = squeeze_env("strawberry", "large", 16.0)
    world = env.world
    snapshot = world.snapshot()
    rot = matrix_to_rot6d(TOP_DOWN)
    closure = obs["pose"][9]
    commands = [np.r_[info["grasp_point"], rot, closure + 0.01 * k] for k in range(1, 6)]

    def replay() -> tuple[dict, np.ndarray]:
        for command in commands:
            obs, *_ = env.step(command)
        return obs, world.state.damage.damage.copy()

    first_obs, first_damage = replay()
    assert first_damage.sum() > snapshot.damage.damage.sum()  # squeezing on did harm
    world.restore(snapshot)
    again_obs, again_damage = replay()
    np.testing.assert_array_equal(again_damage, first_damage)
    for key, value in first_obs.items():
        np.testing.assert_array_equal(again_obs[key], value, err_msg=key)
    env.reset(seed=1)  # another fruit
    with pytest.raises(ValueError, match="another fruit"):
        world.restore(snapshot)
    env.close()
