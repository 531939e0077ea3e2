"""DAgger for the privileged-state regressor of `action_predictability.py`: does training on
the states a cloned policy reaches itself fix its closed loop?

Round 0 fits the regressor on a store's demos and runs it in closed loop (seeds 1000+, as
the predictability bench). Each round then runs the current regressor for ``--rollouts``
episodes on seeds 5000+ (no evaluation seed) and labels every step it visits with what the
expert would command there (`PhaseLabeller`); the regressor is refitted on demos plus every
label so far and evaluated again.

    python bench/dagger_regressor.py data/sb-plain.zarr --seed 1 --rounds 3 [--relative-dims 9]

The labeller is the demonstrator itself, re-reading its phase from the world at every step
(where the fruit is, whether both sensors feel it, where the wrist is) instead of following
its own path, and going on from the policy's last command, so a state no demo reached still
gets the label the expert's rules give it. Steps after the fruit is lost (dropped, knocked
off) get none.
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
from dexfruit.sim.controllers import GraspConfig, Phase, TactileGrasp, expert
from dexfruit.sim.env import PickPlaceEnv
from dexfruit.sim.scene import GOAL_CENTER, GOAL_HALF_SIZE

SIZES = ("small", "medium", "large")
CLOSING_NEAR = 0.012
"""A jaw already closing within this distance (m) of the grasp point is in the close: the
label brings the wrist back to the grasp point and goes on closing, as the expert would,
instead of starting the approach again."""
OVER_GOAL = 0.025
"""A held fruit is being placed once the wrist is this close to the goal's centre (m): the
follower overshoots the carry's end by up to a centimetre."""
MOVED = 0.01
"""The fruit counts as moved off its cradle or onto the goal within this distance (m)."""


class PhaseLabeller:
    """The expert's command for any state: its phase read from the world, not remembered."""

    def __init__(self, grasp: TactileGrasp) -> None:
        self.grasp = grasp

    def reset(self, obs: dict, info: dict, rng: np.random.Generator) -> None:
        self.grasp.reset(obs, info, rng)
        self.start = np.asarray(info["fruit_position"], dtype=float).copy()
        self.start_bottom = float(info["fruit_bottom"])
        self.hold: float | None = None

    def _phase(self, obs: dict, info: dict) -> Phase | None:
        g, c = self.grasp, self.grasp.config
        wrist, measured = obs["pose"][:3], float(obs["pose"][9])
        fruit = np.asarray(info["fruit_position"])
        at_cradle = np.linalg.norm(fruit[:2] - self.start[:2]) < MOVED
        raised = info["fruit_bottom"] > self.start_bottom + 0.5 * MOVED
        over_goal = np.linalg.norm(wrist[:2] - np.asarray(GOAL_CENTER)) < OVER_GOAL
        on_goal = bool(np.all(np.abs(fruit[:2] - np.asarray(GOAL_CENTER)) <= GOAL_HALF_SIZE))
        left, right = g._touching(obs)
        if info["dropped"]:
            return None
        if left and right:
            if self.hold is None:  # first felt now: the expert's squeeze for this width
                width = (1.0 - measured) * g.max_opening
                squeeze = 2.0 * hold_squeeze_of(g, width)
                self.hold = g._closure_for_width(width - squeeze)
            g.hold_closure = self.hold
            if at_cradle and not raised:
                return Phase.LIFT if g.closure >= self.hold - 1e-6 else Phase.SQUEEZE
            if at_cradle and wrist[2] < g.lift_z - c.arrive_tolerance:
                return Phase.LIFT
            if over_goal:
                return Phase.RELEASE if wrist[2] <= g.place_z + c.arrive_tolerance else Phase.PLACE
            return Phase.CARRY
        if on_goal and not raised:
            return Phase.RELEASE if measured >= c.open_closure else Phase.RETREAT
        if not (at_cradle and not raised):
            return None  # knocked off or lost in transit: no sensible label
        g.grasp_point = np.asarray(info["grasp_point"], dtype=float).copy()
        moved = float(np.linalg.norm(wrist - g.last_position))
        closing = max(measured, g.closure) >= 0.5 * g.fast_closure
        near = np.linalg.norm(wrist - g.grasp_point) <= CLOSING_NEAR
        if left or right or g._at(obs, g.grasp_point, moved) or (closing and near):
            return Phase.CLOSE
        near_xy = np.linalg.norm(wrist[:2] - g.grasp_point[:2]) <= c.arrive_tolerance
        return (
            Phase.DESCEND
            if near_xy and wrist[2] < g.lift_z + c.arrive_tolerance
            else Phase.APPROACH
        )

    def label(self, obs: dict, info: dict, last: np.ndarray | None, dt: float):
        """The expert's action in this state, or None once the fruit is lost."""
        g = self.grasp
        if last is not None:  # go on from the policy's command, as the expert goes on from its own
            g.target, g.closure = last[:3].copy(), float(last[9])
        phase = self._phase(obs, info)
        if phase is None:
            return None
        g.phase = phase
        if phase in (Phase.APPROACH, Phase.DESCEND, Phase.RETREAT):
            g.closure = 0.0
        elif phase in (Phase.LIFT, Phase.CARRY, Phase.PLACE):
            g.closure = self.hold
        elif phase is Phase.CLOSE:  # the expert holds the wrist at the grasp point meanwhile
            g.closure = max(g.closure, g.fast_closure)
            g.target = g.grasp_point.copy()
        return g.act(obs, dt)


def hold_squeeze_of(grasp: TactileGrasp, width: float) -> float:
    from dexfruit.sim.controllers import hold_squeeze

    return hold_squeeze(grasp.catalogue, grasp.spec, grasp.config.safety_factor, width)


def labelled_rollouts(
    policy: RegressorPolicy, episodes: int, first_seed: int, safety_factor: float
):
    """Windows and expert-labelled chunks of the policy's own rollouts; and its successes."""
    env = PickPlaceEnv(fruit="strawberry", privileged_state=True)
    catalogue = env.world.catalogue
    grasp = expert(catalogue, catalogue.fruit("strawberry"))
    grasp.base_config = replace(grasp.base_config, safety_factor=safety_factor)
    labeller = PhaseLabeller(grasp)
    config, features, targets, successes = policy.config, [], [], 0
    for episode in range(episodes):
        seed = first_seed + episode
        obs, info = env.reset(seed=seed, options={"size": SIZES[episode % len(SIZES)]})
        policy.reset(obs, info)
        labeller.reset(obs, info, np.random.default_rng([seed, 7]))
        steps, labels, poses, last, lost = [], [], [], None, False
        while True:
            label = None if lost else labeller.label(obs, info, last, 1.0 / env.config.control_hz)
            lost = label is None
            action = policy.act(obs)
            if not lost:
                labels.append(label[TARGET_DIMS])
                steps.append(policy.features(obs))
                poses.append(obs["pose"][TARGET_DIMS])
            last = action
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        successes += bool(info["is_success"])
        if len(steps) < 2:
            continue
        step, label = np.asarray(steps, np.float32), np.asarray(labels, np.float32)
        chunk = chunk_steps(len(step), config)
        features.append(step[chunk[:, : config.n_obs_steps]].reshape(len(step), -1))
        target = label[chunk]
        columns = policy.relative_columns
        latest = np.asarray(poses, np.float32)[chunk[:, config.n_obs_steps - 1]][:, None]
        target[..., columns] -= latest[..., columns]
        targets.append(target)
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
    parser.add_argument(
        "--safety-factor", type=float, default=GraspConfig.safety_factor, help="the shadow's hold"
    )
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument(
        "--relative-dims",
        type=int,
        nargs="*",
        default=(),
        help="pose dimensions (of 0 1 2 9) predicted as offsets from the latest measured pose",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    config = PolicyConfig()
    store = EpisodeStore.open(args.store, mode="r")
    train, _ = train_val_split(store.n_episodes, config.val_ratio, config.seed)
    demo_x, demo_y = windows(store, train, config, tuple(args.relative_dims))
    x, y = demo_x, demo_y
    for round_ in range(args.rounds + 1):
        started = time.perf_counter()
        policy = fit_regressor(
            x, y, config, args.seed, args.steps, config.n_action_steps, tuple(args.relative_dims)
        )
        print(
            f"\n## round {round_}: {len(x)} windows ({len(demo_x)} from demos), "
            f"fit in {time.perf_counter() - started:.0f} s",
            flush=True,
        )
        closed_loop(policy, args.episodes)
        if round_ < args.rounds:
            first = 5000 + round_ * args.rollouts
            new_x, new_y, wins = labelled_rollouts(policy, args.rollouts, first, args.safety_factor)
            print(f"labelled {args.rollouts} rollouts (seeds {first}+): {wins} succeeded")
            x, y = torch.cat([x, new_x]), torch.cat([y, new_y])


if __name__ == "__main__":
    main()
