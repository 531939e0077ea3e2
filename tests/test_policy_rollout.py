"""A trained policy driving the simulated world through the rollout runner and the CLI."""

import json

import pytest
import torch
from test_policy import tiny_config as policy_tiny_config

from dexfruit.cli import main
from dexfruit.evaluation.config import RolloutConfig
from dexfruit.evaluation.rollout import run_rollouts
from dexfruit.policy.checkpoint import CheckpointError
from dexfruit.policy.train import train
from dexfruit.sim.collect import collect
from dexfruit.sim.config import CollectConfig


def tiny_config(**overrides):
    """test_policy's tiny network, one short epoch: enough for the loop to run end to end."""
    return policy_tiny_config(**({"warmup_steps": 2, "epochs": 1, "val_ratio": 0.34} | overrides))


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("policy")
    store = root / "tomato.zarr"
    collect(
        CollectConfig(
            fruit="tomato", sizes=("small",), episodes=3, seed=0, image_size=32, tactile_size=32
        ),
        store,
        progress=False,
    )
    train(tiny_config(), store, root / "run", progress=False)
    return root / "run"


def test_rollout_runs_a_checkpoint_in_the_simulator(run_dir, capsys):
    code = main(
        [
            "rollout",
            "--checkpoint",
            str(run_dir),
            "--fruit",
            "tomato",
            "--size",
            "small",
            "--episodes",
            "1",
            "--seed",
            "3",
            "--image-size",
            "32",
            "--tactile-size",
            "32",
            "--max-steps",
            "12",
            "--samples",
            "3",
            "--device",
            "cpu",
            "--json",
            "--no-progress",
        ]
    )
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    for key in ("success_rate", "drop_rate", "bruise_pct", "stiffness_pct", "steps_per_second"):
        assert key in report
    assert report["config"]["checkpoint"] == str(run_dir)
    assert report["config"]["samples"] == 3
    assert report["config"]["device"] == "cpu"


def test_policy_rollouts_are_reproducible_and_latency_drops_actions(run_dir):
    config = RolloutConfig(
        fruit="tomato",
        size="small",
        episodes=1,
        seed=1,
        image_size=32,
        tactile_size=32,
        max_steps=10,
        checkpoint=str(run_dir),
    )
    a = run_rollouts(config, progress=False)["episodes"][0]
    b = run_rollouts(config, progress=False)["episodes"][0]
    assert a == b
    with pytest.raises(ValueError, match="latency_steps"):
        run_rollouts(RolloutConfig(**{**config.__dict__, "latency_steps": 4}), progress=False)


def test_action_steps_sets_how_many_actions_of_each_chunk_run(run_dir):
    """The default runs the policy's own n_action_steps (what it was trained for, so shipped
    figures stand); fewer replan sooner, more run further into the predicted horizon."""
    import numpy as np

    from dexfruit.evaluation.policy_controller import PolicyController
    from dexfruit.policy import Policy
    from dexfruit.sim.env import PickPlaceEnv

    env = PickPlaceEnv(fruit="tomato", size="small", image_size=32, tactile_size=32)
    obs, info = env.reset(seed=0)
    env.close()
    policy = Policy.load(run_dir)
    ahead = policy.config.horizon - policy.config.n_obs_steps + 1

    def predictions(controller: PolicyController, steps: int) -> tuple[int, list]:
        calls, actions = 0, []
        controller.reset(obs, info, np.random.default_rng([0, 1]))
        for _ in range(steps):
            calls += not controller.queue
            actions.append(controller.act(obs))
        return calls, actions

    default_calls, default_actions = predictions(PolicyController(policy), 12)
    same_calls, same_actions = predictions(
        PolicyController(policy, action_steps=policy.config.n_action_steps), 12
    )
    assert default_calls == same_calls == -(-12 // policy.config.n_action_steps)
    np.testing.assert_array_equal(default_actions, same_actions)
    assert predictions(PolicyController(policy, action_steps=2), 12)[0] == 6
    longest = PolicyController(policy, action_steps=ahead)
    assert predictions(longest, ahead)[0] == 1
    for bad in (0, ahead + 1):
        with pytest.raises(ValueError, match="action_steps"):
            PolicyController(policy, action_steps=bad)
    with pytest.raises(ValueError, match="latency_steps"):
        PolicyController(policy, latency_steps=2, action_steps=2)


def test_every_episode_draws_its_own_sampling_noise(run_dir):
    # The same observations in two episodes must not give the same chunk: reseeding every
    # episode with one seed made a row of "independent" trials replay one noise sequence.
    import numpy as np

    from dexfruit.evaluation.policy_controller import PolicyController
    from dexfruit.policy import Policy
    from dexfruit.sim.env import PickPlaceEnv

    env = PickPlaceEnv(fruit="tomato", size="small", image_size=32, tactile_size=32)
    obs, info = env.reset(seed=0)
    env.close()
    controller = PolicyController(Policy.load(run_dir))

    def first_action(episode_seed: int) -> np.ndarray:
        controller.reset(obs, info, np.random.default_rng([episode_seed, 1]))
        return controller.act(obs)

    np.testing.assert_array_equal(first_action(0), first_action(0))
    assert not np.allclose(first_action(0), first_action(1))


def test_an_exported_policy_acts_like_its_checkpoint_and_keeps_the_model_card(
    run_dir, tmp_path, capsys
):
    import numpy as np

    from dexfruit.policy import Policy
    from dexfruit.sim.env import PickPlaceEnv

    out = tmp_path / "models" / "tomato" / "touch"
    assert main(["export-policy", str(run_dir), str(out)]) == 0
    assert {f.name for f in out.iterdir()} == {
        "ema.safetensors",
        "config.json",
        "normalizer.json",
        "meta.json",
    }
    (out / "README.md").write_text("card")
    assert main(["export-policy", str(run_dir), str(out)]) == 0  # re-export keeps the card
    assert (out / "README.md").read_text() == "card"
    env = PickPlaceEnv(fruit="tomato", size="small", image_size=32, tactile_size=32)
    obs, _ = env.reset(seed=0)
    env.close()
    a, b = Policy.load(run_dir, seed=4), Policy.load(out, seed=4)
    np.testing.assert_array_equal(a.predict([obs, obs]), b.predict([obs, obs]))
    half = tmp_path / "half"
    assert main(["export-policy", str(run_dir), str(half), "--half"]) == 0
    full_size, half_size = ((d / "ema.safetensors").stat().st_size for d in (out, half))
    assert half_size < 0.6 * full_size
    assert json.loads((half / "meta.json").read_text())["weights_dtype"] == "float16"
    c = Policy.load(half, seed=4)  # float16 on disk, float32 in the network
    for (name, full), rounded in zip(
        a.model.state_dict().items(), c.model.state_dict().values(), strict=True
    ):
        assert rounded.dtype == full.dtype, name
        if full.is_floating_point():  # only float16's rounding: 11 significant bits
            torch.testing.assert_close(rounded, full, rtol=2**-10, atol=1e-7)
    # the sampler amplifies the rounding a little, so the chunk is close, not equal
    np.testing.assert_allclose(c.predict([obs, obs]), a.predict([obs, obs]), atol=0.06)
    assert main(["export-policy", str(tmp_path), str(tmp_path / "x")]) == 2
    assert "not a complete policy checkpoint" in capsys.readouterr().err


def test_a_checkpoint_of_another_variant_is_refused(run_dir):
    from dexfruit.policy import Policy

    with pytest.raises(CheckpointError, match="not the requested 'touch'"):
        Policy.load(run_dir, variant="touch")


def test_the_state_reference_trains_on_collected_demos_and_runs_in_the_simulator(run_dir, tmp_path):
    # The store the fixture collected records the privileged fruit state; the rollout env
    # provides it, so the diagnostic policy runs end to end like any checkpoint.
    last = train(
        tiny_config(variant="state"),
        run_dir.parent / "tomato.zarr",
        tmp_path / "state",
        progress=False,
    )
    report = run_rollouts(
        RolloutConfig(
            checkpoint=str(last),
            fruit="tomato",
            size="small",
            episodes=1,
            seed=3,
            image_size=32,
            tactile_size=32,
            max_steps=12,
        ),
        progress=False,
    )
    assert report["episodes"][0]["steps"] == 12


def test_any_controller_object_can_be_rolled_out():
    from dexfruit.sim.controllers import TactileGrasp

    config = RolloutConfig(
        controller="scripted",
        fruit="tomato",
        size="small",
        episodes=1,
        seed=3,
        image_size=32,
        tactile_size=32,
        max_steps=40,
    )
    by_name = run_rollouts(config, progress=False)

    class Recording:
        """Wraps the scripted grasp, counting the steps it is asked for."""

        def __init__(self) -> None:
            self.calls = 0

        def reset(self, obs, info, rng=None) -> None:
            from dexfruit.sim.catalogue import load_catalogue

            catalogue = load_catalogue()
            self.inner = TactileGrasp(catalogue, catalogue.fruit("tomato"))
            self.inner.reset(obs, info, rng)

        def act(self, obs, dt=0.1):
            self.calls += 1
            return self.inner.act(obs, dt)

    recording = Recording()
    seen = []
    given = run_rollouts(
        config,
        progress=False,
        controller=recording,
        on_step=lambda ep, obs, action, info: seen.append((ep, action, info["grasp_point"])),
    )
    assert recording.calls == given["episodes"][0]["steps"] == by_name["episodes"][0]["steps"]
    # on_step saw each step once, with the action that ran and the simulator's info
    assert len(seen) == recording.calls and {ep for ep, _, _ in seen} == {0}
    assert all(action.shape == (10,) and point.shape == (3,) for _, action, point in seen)
    assert given["episodes"][0]["bruise_pct"] == by_name["episodes"][0]["bruise_pct"]
