"""DAgger for the privileged-state regressor of `action_predictability.py`: does training on
the states a cloned policy reaches itself fix its closed loop?

Round 0 fits the regressor on a store's demos and runs it in closed loop (seeds 1000+, as
the predictability bench). Each round then runs the current regressor for ``--rollouts``
episodes on seeds 5000+ (no evaluation seed) while the expert shadows it: the expert sees
the same observations, its wrist target is first moved to the policy's last command, and
its command labels the step (its jaw keeps its own command, so a loose grip in transit is
labelled with the hold). The regressor is refitted on demos plus every label so far and
evaluated again.

    python bench/dagger_regressor.py data/sb-plain.zarr --seed 1 --rounds 3

The shadow expert is a crude labeller off the demonstrated path (its phases follow its own
waypoints), see docs/policy.md ("Closed loop is where it fails").
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
import torch
from action_predictability import (
    TARGET_DIMS,
    RegressorPolicy,
    closed_loop,
    fit_regressor,
    windows,
)

from dexfruit.data import EpisodeStore
from dexfruit.data.sampler import train_val_split
from dexfruit.policy.config import PolicyConfig
from dexfruit.policy.dataset import chunk_steps
from dexfruit.sim.controllers import expert
from dexfruit.sim.env import PickPlaceEnv

SIZES = ("small", "medium", "large")


def shadowed(policy: RegressorPolicy, episodes: int, first_seed: int, safety_factor: float):
    """Windows and expert-labelled chunks of the policy's own rollouts; and its successes."""
    env = PickPlaceEnv(fruit="strawberry", privileged_state=True)
    catalogue = env.world.catalogue
    shadow = expert(catalogue, catalogue.fruit("strawberry"))
    shadow.base_config = replace(shadow.base_config, safety_factor=safety_factor)
    config, features, targets, successes = policy.config, [], [], 0
    for episode in range(episodes):
        seed = first_seed + episode
        obs, info = env.reset(seed=seed, options={"size": SIZES[episode % len(SIZES)]})
        policy.reset(obs, info)
        shadow.reset(obs, info, np.random.default_rng([seed, 7]))
        steps, labels, last = [], [], None
        while True:
            action = policy.act(obs)
            if last is not None:
                shadow.target = last[:3].copy()  # the expert goes on from the policy's command
            labels.append(shadow.act(obs, 1.0 / env.config.control_hz)[TARGET_DIMS])
            steps.append(policy.features(obs))
            last = action
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        successes += bool(info["is_success"])
        step, label = np.asarray(steps, np.float32), np.asarray(labels, np.float32)
        chunk = chunk_steps(len(step), config)
        features.append(step[chunk[:, : config.n_obs_steps]].reshape(len(step), -1))
        targets.append(label[chunk])
    env.close()
    x, y = (torch.from_numpy(np.concatenate(a)) for a in (features, targets))
    return x, y, successes


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("store", help="episode store with the fruit state (strawberries)")
    parser.add_argument("--seed", type=int, default=0, help="regressor seed")
    parser.add_argument("--rounds", type=int, default=3, help="DAgger rounds after round 0")
    parser.add_argument("--rollouts", type=int, default=60, help="shadowed rollouts per round")
    parser.add_argument("--episodes", type=int, default=24, help="evaluation fruit per size")
    parser.add_argument("--steps", type=int, default=4000, help="regressor training steps")
    parser.add_argument("--safety-factor", type=float, default=2.0, help="the shadow's hold")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    config = PolicyConfig()
    store = EpisodeStore.open(args.store, mode="r")
    train, _ = train_val_split(store.n_episodes, config.val_ratio, config.seed)
    demo_x, demo_y = windows(store, train, config)
    x, y = demo_x, demo_y
    for round_ in range(args.rounds + 1):
        started = time.perf_counter()
        policy = fit_regressor(x, y, config, args.seed, args.steps, config.n_action_steps)
        print(
            f"\n## round {round_}: {len(x)} windows ({len(demo_x)} from demos), "
            f"fit in {time.perf_counter() - started:.0f} s",
            flush=True,
        )
        closed_loop(policy, args.episodes)
        if round_ < args.rounds:
            first = 5000 + round_ * args.rollouts
            new_x, new_y, wins = shadowed(policy, args.rollouts, first, args.safety_factor)
            print(f"shadowed {args.rollouts} rollouts (seeds {first}+): {wins} succeeded")
            x, y = torch.cat([x, new_x]), torch.cat([y, new_y])


if __name__ == "__main__":
    main()
