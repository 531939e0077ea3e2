"""Expert demonstrations into the episode store, end to end, including a killed collector."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dexfruit.cli import main
from dexfruit.data import EpisodeStore, store_info, validate_store
from dexfruit.sim.catalogue import load_catalogue
from dexfruit.sim.collect import JawPerturbation, SmoothNoise
from dexfruit.sim.controllers import GraspConfig, TactileGrasp

ARGS = ["--fruit", "tomato", "--size", "small", "--image-size", "32", "--tactile-size", "32"]


def test_collect_writes_successful_demos_with_their_metadata(tmp_path, capsys):
    out = tmp_path / "tomato.zarr"
    assert (
        main(
            [
                "collect",
                *ARGS,
                "--episodes",
                "2",
                "--seed",
                "5",
                "--out",
                str(out),
                "--no-progress",
                "--json",
            ]
        )
        == 0
    )
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] == 2 and summary["success_rate"] == 1.0
    assert main(["data", "info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert {"episodes", "frames", "keys"} <= set(info)
    assert {
        "wrist_rgb",
        "tactile_left",
        "tactile_right",
        "pose",
        "action",
        "contact_energy",
    } <= set(info["keys"])
    with EpisodeStore.open(out) as store:
        assert store.attrs["fruit"] == "tomato"
        ep = store.get_episode(0)
        # The expert touched the fruit: energy crosses tau while the gripper holds it.
        assert ep["contact_energy"].max() > 500 and ep["contact_energy"][0].max() < 200
        # The action is the commanded target: the recorded pose follows it.
        assert np.abs(ep["action"][:, :3] - ep["pose"][:, :3]).max() < 0.05
        assert ep["is_success"][-1]
        # The privileged fruit state (grasp point, bottom) for the reference policy: the
        # fruit stands still on its cradle until grasped, then rides up with the jaw.
        state = ep["fruit_state"]
        assert state.shape == (len(ep["pose"]), 4)
        assert np.ptp(state[:10], axis=0).max() < 1e-3 and state[:, 2].max() > state[0, 2] + 0.03


def test_a_killed_collector_keeps_finished_episodes_and_resumes(tmp_path):
    out = tmp_path / "killed.zarr"
    cmd = [
        sys.executable,
        "-m",
        "dexfruit.cli",
        "collect",
        *ARGS,
        "--episodes",
        "20",
        "--out",
        str(out),
        "--no-progress",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    episodes = 0
    while time.time() < deadline and episodes < 2:
        time.sleep(0.3)
        try:
            episodes = store_info(out)["episodes"]
        except Exception:  # not created yet
            continue
    # The collector goes straight on to the next episode: the kill lands inside it (or in
    # the commit of the one just seen, which the store survives as well).
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert episodes >= 2
    validate_store(out, require_episodes=True)
    with EpisodeStore.open(out) as store:
        kept = store.n_episodes
        seeds = list(store.episode_seed)
        first = store.get_episode(0)["pose"].copy()
    assert kept >= 2
    # Resume: the same command asks for one more episode and continues after the last seed.
    assert (
        main(["collect", *ARGS, "--episodes", str(kept + 1), "--out", str(out), "--no-progress"])
        == 0
    )
    with EpisodeStore.open(out) as store:
        assert store.n_episodes == kept + 1
        assert list(store.episode_seed[:kept]) == seeds
        assert store.episode_seed[-1] > max(seeds)
        np.testing.assert_array_equal(store.get_episode(0)["pose"], first)


@settings(max_examples=20, deadline=None)
@given(std=st.floats(1e-4, 1e-2), seed=st.integers(0, 2**31))
def test_dart_noise_has_its_std_and_fades_without_jumps_on_contact(std: float, seed: int):
    noise = SmoothNoise(std, time_constant=0.5, dt=0.1, rng=np.random.default_rng(seed))
    values = np.array([noise.step(touching=False) for _ in range(4000)])
    assert 0.85 * std < values.std() < 1.15 * std
    start = np.abs(noise.value).max()
    faded = np.array([noise.step(touching=True) for _ in range(60)])
    assert np.all(np.abs(np.diff(faded, axis=0)) <= start * 0.2 + 1e-12)  # smooth, no jump
    assert np.abs(faded[-1]).max() < 1e-4 * start


def test_dart_collect_records_expert_commands_from_states_off_the_path(tmp_path):
    plain, noisy = tmp_path / "plain.zarr", tmp_path / "noisy.zarr"
    for out, extra in ((plain, []), (noisy, ["--action-noise", "0.002"])):
        common = ["--episodes", "1", "--seed", "5", "--out", str(out), "--no-progress"]
        assert main(["collect", *ARGS, *common, *extra]) == 0
    with EpisodeStore.open(plain) as a, EpisodeStore.open(noisy) as b:
        assert b.attrs["collect"]["action_noise"] == 0.002
        assert b.episode_info(0)["action_noise"] == 0.002
        ep_a, ep_b = a.get_episode(0), b.get_episode(0)

    # The approach is planned open-loop, so both runs command the same path for their
    # first steps; the noisy wrist is off the plain one on every axis, along the jaw
    # (world y here) too: sideways drift needs corrective labels as well.
    approach = slice(1, 12)
    np.testing.assert_allclose(ep_a["action"][approach], ep_b["action"][approach], atol=1e-6)
    drift = np.abs(ep_b["pose"][approach, :3] - ep_a["pose"][approach, :3])
    assert np.all(np.median(drift, axis=0) > 0.0005)
    # While the jaw closes on the fruit the push along the jaw has faded: a finger pushed
    # sideways into the fruit would roll it off its cradle.
    closing = (ep_b["contact_energy"].max(axis=1) < 200) & (ep_b["pose"][:, 9] > 0.3)
    along = np.abs(ep_b["pose"][closing, 1] - ep_b["action"][closing, 1])
    assert len(along) > 3 and np.median(along) < np.median(drift[:, 1])


def test_hold_noise_moves_the_wrist_only_while_the_jaw_squeezes_and_labels_the_grasp_height(
    tmp_path,
):
    plain, held = tmp_path / "plain.zarr", tmp_path / "held.zarr"
    for out, extra in ((plain, []), (held, ["--hold-noise", "0.002"])):
        common = ["--episodes", "1", "--seed", "5", "--out", str(out), "--no-progress"]
        assert main(["collect", *ARGS, *common, *extra]) == 0
    with EpisodeStore.open(plain) as a, EpisodeStore.open(held) as b:
        assert b.attrs["collect"]["hold_noise"] == 0.002
        assert b.episode_info(0)["hold_noise"] == 0.002
        ep_a, ep_b = a.get_episode(0), b.get_episode(0)
    # Until the expert starts to close, nothing differs: the noise is at rest.
    closing = int(np.argmax(ep_b["action"][:, 9] > 0.0))
    assert closing > 5
    np.testing.assert_array_equal(ep_a["pose"][:closing], ep_b["pose"][:closing])
    # While it closes and squeezes, the label holds the grasp height and the wrist is
    # pushed up and down off it (vertical only: x and y follow the label as before).
    grasp_z = ep_b["action"][closing, 2]
    squeeze = np.flatnonzero(np.isclose(ep_b["action"][:, 2], grasp_z, atol=1e-6))
    squeeze = squeeze[squeeze > closing + 3]
    assert len(squeeze) > 5
    off = np.abs(ep_b["pose"][squeeze, 2] - grasp_z)
    plain_off = np.abs(ep_a["pose"][squeeze, 2] - ep_a["action"][squeeze, 2])
    assert np.median(off) > 0.0003 > np.median(plain_off)


def test_jaw_perturbation_stalls_and_wanders_in_free_air_only():
    always = JawPerturbation(0.0, 1.0, 0.5, 0.1, np.random.default_rng(0))
    assert {always.step(0.3 + 0.01 * k, touching=False) for k in range(10)} == {0.0}
    jaw = JawPerturbation(0.0, 0.3, 0.5, 0.1, np.random.default_rng(0))
    executed = np.array([jaw.step(0.3 + 0.01 * k, touching=False) for k in range(40)])
    commands = 0.3 + 0.01 * np.arange(40)
    stalled = np.r_[False, np.diff(executed) == 0]
    assert 0 < stalled.sum() < 30  # stalls now and then, where the jaw was
    np.testing.assert_allclose(executed[~stalled], commands[~stalled])  # then catches up
    assert jaw.step(0.55, touching=True) == 0.55  # touching: no stall
    noisy = JawPerturbation(0.03, 0.0, 0.5, 0.1, np.random.default_rng(1))
    offsets = np.array([noisy.step(0.5, touching=False) for _ in range(3000)]) - 0.5
    assert 0.02 < offsets.std() < 0.04
    last = offsets[-1]
    faded = np.array([noisy.step(0.5, touching=True) for _ in range(60)]) - 0.5
    assert np.all(np.abs(np.diff(np.r_[last, faded])) <= abs(last) * 0.2 + 1e-12)  # no jump
    assert abs(faded[-1]) < 1e-4


def test_dart_jaw_perturbation_is_recorded_and_kept_off_contact(tmp_path):
    out = tmp_path / "jaw.zarr"
    extra = ["--gripper-noise", "0.03", "--gripper-pauses", "0.2"]
    common = ["--episodes", "1", "--seed", "5", "--out", str(out), "--no-progress"]
    assert main(["collect", *ARGS, *common, *extra]) == 0
    with EpisodeStore.open(out) as store:
        assert store.attrs["collect"]["gripper_pause_rate"] == 0.2
        assert store.episode_info(0)["gripper_noise"] == 0.03
        ep = store.get_episode(0)
    # The expert's label closes on from the measured jaw, pauses or not: while feeling (jaw
    # between the fast close and contact) the command leads the measured closure by one
    # step at the feeling speed plus the servo deflection that presses with touch_force.
    catalogue = load_catalogue()
    grasp = TactileGrasp(catalogue, catalogue.fruit("tomato"))
    step = GraspConfig().close_speed * 0.1 / catalogue.gripper.max_opening
    feeling = (ep["action"][:, 9] > grasp.fast_closure + 0.01) & (
        ep["contact_energy"].max(axis=1) < 200
    )
    lead = ep["action"][feeling, 9] - ep["pose"][feeling, 9]
    assert len(lead) > 3
    assert np.allclose(lead, step + grasp.touch_press, atol=1e-3)


def test_early_close_closes_the_executed_jaw_above_the_fruit_and_labels_it_open(tmp_path):
    out = tmp_path / "early.zarr"
    common = ["--episodes", "1", "--seed", "5", "--out", str(out), "--no-progress"]
    assert main(["collect", *ARGS, *common, "--early-close", "1"]) == 0
    with EpisodeStore.open(out) as store:
        assert store.attrs["collect"]["early_close_rate"] == 1.0
        record = store.episode_info(0)
        ep = store.get_episode(0)
    level = record["early_close"]
    contact = 1.0 - record["fruit"]["width"] / load_catalogue().gripper.max_opening
    assert 0.3 * contact <= level <= 0.9 * contact
    # Before the expert's own close the jaw was measured part-closed, yet the label said open.
    before_close = int(np.argmax(ep["action"][:, 9] > 0.0))
    jaw = ep["pose"][:before_close, 9]
    assert np.all(ep["action"][:before_close, 9] == 0.0)
    assert (jaw > 0.5 * level).sum() >= 2
    assert jaw.max() == pytest.approx(level, abs=0.02)


def test_the_expert_draws_its_speed_per_episode_within_the_spread():
    import pytest

    from dexfruit.sim.controllers import GraspConfig, expert
    from dexfruit.sim.env import PickPlaceEnv

    env = PickPlaceEnv(fruit="tomato", size="small", image_size=32, tactile_size=32)
    spec = env.world.catalogue.fruit("tomato")
    obs, info = env.reset(seed=0)
    speeds = set()
    for spread in (0.0, 0.04):
        controller = expert(env.world.catalogue, spec, speed_spread=spread)
        for k in range(6):
            controller.reset(obs, info, np.random.default_rng(k))
            speeds.add((spread, round(controller.config.speed, 6)))
    default = GraspConfig().speed
    assert {s for p, s in speeds if p == 0.0} == {default}
    spread_speeds = [s for p, s in speeds if p == 0.04]
    assert len(spread_speeds) == 6 and all(abs(s - default) <= 0.04 for s in spread_speeds)
    with pytest.raises(ValueError, match="speed_spread"):
        expert(env.world.catalogue, spec, default)
    env.close()
