"""Run episodes of a controller in the simulated world and report the paper's metrics.

Metrics (paper Section V): success = fruit moved from the start to the goal
(independent of damage); drop rate (fell onto the table off the goal); miss rate
(never lifted off the pedestal: the jaw closed short of it or it slipped out
at lift-off); bruise % = true bruised surface share from
the simulator's damage state; % stiffness = probe after / before (Section IV-C).
With `same_fruit` every episode regrasps one fruit instance, carrying its damage,
as the paper's protocol does (25-50 trials per fruit).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import numpy as np
from scipy.stats import binomtest
from tqdm import tqdm

from dexfruit.evaluation.config import RolloutConfig
from dexfruit.sim.config import WorldConfig
from dexfruit.sim.controllers import CONTROLLERS
from dexfruit.sim.env import PickPlaceEnv
from dexfruit.sim.probe import stiffness_pct, write_probe_csv
from dexfruit.sim.world import FruitWorld
from dexfruit.tactile import TACTILE_KEYS
from dexfruit.video import check_video_path, sensor_mosaic, write_video


def make_controller(config: RolloutConfig, catalogue, spec):
    """The scripted controller named in the config, or the policy of its checkpoint."""
    if config.checkpoint is None:
        if config.controller not in CONTROLLERS:
            raise ValueError(
                f"unknown controller {config.controller!r}; choose {sorted(CONTROLLERS)}"
            )
        return CONTROLLERS[config.controller](catalogue, spec)
    from dexfruit.evaluation.policy_controller import PolicyController
    from dexfruit.policy import Policy

    policy = Policy.load(
        config.checkpoint, seed=config.seed, samples=config.samples, device=config.device
    )
    return PolicyController(policy, config.latency_steps, config.action_steps)


FAILURES = ("missed grasp", "knocked off", "dropped in transit", "not released", "not placed")
"""How an episode fails, from the simulator's end state (`failure_kind`)."""


def success_interval(successes: int, trials: int) -> list[float]:
    """95 % Wilson score interval of a success rate (sound at 0/n and n/n, unlike +-2 sigma)."""
    ci = binomtest(successes, trials).proportion_ci(confidence_level=0.95, method="wilson")
    return [float(ci.low), float(ci.high)]


def failure_kind(success: bool, dropped: bool, lifted: bool, held: bool) -> str | None:
    """None for a success, else which of `FAILURES`: where in the task it went wrong.

    knocked off = fell onto the table before it was ever lifted clear of the cradle;
    missed grasp = never lifted, still on its cradle; dropped in transit = fell after
    lift-off; not released = still held when the episode ended; not placed = let go but
    not resting on the goal (e.g. set down on its edge, or still rolling).
    """
    if success:
        return None
    if dropped:
        return "dropped in transit" if lifted else "knocked off"
    if not lifted:
        return "missed grasp"
    return "not released" if held else "not placed"


def run_rollouts(
    config: RolloutConfig,
    video_path: str | Path | None = None,
    video_episodes: int = 2,
    progress: bool = True,
    controller=None,
    on_fruit: Callable[[FruitWorld, int], None] | None = None,
    rerun_path: str | Path | None = None,
    probe_dir: str | Path | None = None,
    on_step: Callable[[int, dict, np.ndarray, dict], None] | None = None,
) -> dict:
    """Run the episodes; returns the metrics as a JSON-ready dict.

    ``video_path`` films the first ``video_episodes`` episodes; ``rerun_path`` (.rrd)
    records the same episodes for the rerun viewer (`dexfruit.data.rerun_log`).
    ``probe_dir`` receives the stiffness probe of the first episode's fruit before it
    (``before.csv``) and of the last episode's after it (``after.csv``).

    ``controller``: any object with ``reset(obs, info, rng)`` and ``act(obs, dt)`` to run
    instead of the one `make_controller` makes from the config (e.g. a diagnostic policy).
    ``on_fruit(world, episodes_done)`` is called after the first reset (0) and after the
    last episode (``config.episodes``), e.g. to scan the fruit a regrasp series handled.
    ``on_step(episode, obs, action, info)`` sees every step after the simulator ran it
    (e.g. to trace where the fingers met the fruit in an episode that failed).
    """
    if config.episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {config.episodes}")
    if config.max_steps < 1:  # zero-step episodes would report every one a miss
        raise ValueError(f"max_steps must be at least 1, got {config.max_steps}")
    if config.checkpoint is None and (
        config.samples != 1
        or config.latency_steps != 0
        or config.action_steps is not None
        or config.device != "cpu"
    ):
        raise ValueError(
            "--samples, --latency-steps, --action-steps and --device set how a trained policy "
            "runs; pass --checkpoint, or leave them out for a scripted controller"
        )
    if video_path is not None:
        check_video_path(video_path)
    world = WorldConfig(  # checked here, before any episode
        image_size=config.image_size,
        tactile_size=config.tactile_size,
        start_spread=config.start_spread,
        tactile_config=config.tactile_config,
    )
    rerun = None
    if rerun_path is not None:  # the name is checked before any episode runs
        from dexfruit.data.rerun_log import RerunLog  # the recording SDK only when asked

        rerun = RerunLog(rerun_path, f"rollout-{config.fruit}-{config.seed}", world.control_hz)
    env = PickPlaceEnv(
        fruit=config.fruit,
        size=config.size,
        same_fruit=config.same_fruit,
        max_steps=config.max_steps,
        config=world,
        privileged_state=True,  # read only by the low-dimensional reference policy
    )
    if controller is None:
        controller = make_controller(
            config, env.world.catalogue, env.world.catalogue.fruit(config.fruit)
        )
    frames: list[np.ndarray] = []
    episodes = []
    steps, step_time = 0, 0.0
    bar = tqdm(
        range(config.episodes),
        desc=f"{config.controller} {config.fruit}/{config.size}",
        disable=not progress,
        unit="ep",
    )
    for ep in bar:
        obs, info = env.reset(seed=config.seed + ep if ep == 0 or not config.same_fruit else None)
        # Where the pedestal stands (`--start-spread`): what a touch-only policy cannot see.
        start_offset_mm = (1000.0 * env.world.state.pedestal_offset).round(2).tolist()
        if ep == 0 and on_fruit is not None:
            on_fruit(env.world, 0)
        before = env.initial_probe if config.same_fruit else env.probe()
        if ep == 0 and probe_dir is not None:
            write_probe_csv(before, Path(probe_dir) / "before.csv")
        # Each episode's own stream (the expert's manner, a policy's sampling noise) from its
        # own seed, so trials are independent and N episodes from seed K record what N
        # one-episode runs from K, K+1, ... do (how `evaluate` shares trials out).
        controller.reset(obs, info, np.random.default_rng([config.seed + ep, 1]))
        hold_forces = []
        filmed = ep < video_episodes
        if rerun is not None and filmed:
            rerun.new_episode()
        while True:
            action = controller.act(obs, 1.0 / env.config.control_hz)
            if rerun is not None and filmed:
                rerun.step(obs, action)
            t0 = time.perf_counter()
            obs, _, terminated, truncated, info = env.step(action)
            step_time += time.perf_counter() - t0
            steps += 1
            if on_step is not None:
                on_step(ep, obs, action, info)
            if info["held"]:
                hold_forces.append(float(info["contact_force"].mean()))
            if video_path is not None and filmed:
                frames.append(sensor_mosaic(obs, obs[TACTILE_KEYS[0]].shape[0]))
            if terminated or truncated:
                break
        after = env.probe()
        episodes.append(
            {
                "episode": ep,
                "success": info["is_success"],
                "dropped": info["dropped"],
                "lifted": info["lifted"],
                "failure": failure_kind(
                    info["is_success"], info["dropped"], info["lifted"], info["held"]
                ),
                "steps": env.steps,
                "bruise_pct": 100.0 * info["bruise_fraction"],
                "stiffness_pct": stiffness_pct(before, after),
                "max_contact_force_n": info["max_contact_force"].tolist(),
                "hold_force_n": float(np.median(hold_forces)) if hold_forces else 0.0,
                "fruit": info["fruit"],
                "start_offset_mm": start_offset_mm,
            }
        )
        bar.set_postfix(success=np.mean([e["success"] for e in episodes]))
    if probe_dir is not None:
        write_probe_csv(after, Path(probe_dir) / "after.csv")
    if on_fruit is not None:
        on_fruit(env.world, config.episodes)
    env.close()
    if video_path is not None and frames:
        write_video(video_path, frames, fps=env.config.control_hz)
    if rerun is not None:
        rerun.close()
    per_fruit = episodes[-1:] if config.same_fruit else episodes
    successes = int(sum(e["success"] for e in episodes))
    return {
        "config": asdict(config),
        "success_rate": float(np.mean([e["success"] for e in episodes])),
        "successes": successes,
        "success_ci95": success_interval(successes, len(episodes)),
        "drop_rate": float(np.mean([e["dropped"] for e in episodes])),
        "miss_rate": float(np.mean([not e["lifted"] for e in episodes])),
        "failures": {kind: sum(e["failure"] == kind for e in episodes) for kind in FAILURES},
        "bruise_pct": float(np.mean([e["bruise_pct"] for e in per_fruit])),
        "stiffness_pct": float(np.mean([e["stiffness_pct"] for e in per_fruit])),
        "hold_force_n": float(np.mean([e["hold_force_n"] for e in episodes])),
        "max_contact_force_n": float(np.max([e["max_contact_force_n"] for e in episodes])),
        "steps_per_second": steps / step_time if step_time > 0 else 0.0,
        "episodes": episodes,
    }
