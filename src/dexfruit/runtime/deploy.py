"""Run a trained policy on a robot at its control rate, the way the hardware needs it.

Each tick (10 Hz) reads an observation, sends the action planned for that tick through the
safety layer, and sleeps to the next deadline. The next chunk is computed in a worker
thread while the current one executes: its prediction starts from the newest observation
a few ticks before the current chunk's ``n_action_steps`` run out (one tick more than the
last prediction took), and when it lands, its actions for ticks already past are dropped
(the paper's loop blocked on inference instead). Each chunk keeps the rest of its predicted
horizon as a reserve: while the next chunk is late, those actions run (counted as
``reserve_ticks``), so a policy slower than a tick keeps moving. A tick with no planned
action left holds the arm and counts as missed. The same code drives `SimRobot` and the
xArm (`dexfruit.robot`).
"""

from __future__ import annotations

import math
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from dexfruit.robot.interface import Robot
from dexfruit.robot.safety import SafetyLayer
from dexfruit.runtime.config import DeployConfig


@dataclass
class _Plan:
    """A predicted chunk: action j is meant for tick ``start + j``."""

    start: int
    actions: np.ndarray
    """Every predicted action from ``start`` on (`Policy.predict_ahead`): the chunk's
    ``n_action_steps`` and then its reserve."""

    def action(self, tick: int) -> np.ndarray | None:
        j = tick - self.start
        return self.actions[j] if 0 <= j < len(self.actions) else None


def deploy(
    robot: Robot,
    policy: Any,
    config: DeployConfig | None = None,
    progress: bool = True,
    safety: SafetyLayer | None = None,
    rerun_path: str | Path | None = None,
) -> dict[str, Any]:
    """Run ``config.episodes`` episodes of ``policy`` (a `dexfruit.policy.Policy`) on a
    connected ``robot``; returns the loop's timing, the safety stops and, on a simulated
    robot, the success rate. ``safety`` is a layer the caller holds (to press its e-stop
    from another thread); by default one is made from ``config.safety``. ``rerun_path``
    (.rrd) records every tick, the observation and the target actually sent, for the rerun
    viewer (`dexfruit.data.rerun_log`, the recording of `rollout` and `data view`)."""
    config = config or DeployConfig()
    period = 1.0 / robot.control_hz
    if safety is None:
        safety = SafetyLayer(config.safety, robot.control_hz)
    n_obs, n_action = policy.config.n_obs_steps, policy.config.n_action_steps
    episodes, latencies, lateness = [], [], []
    rerun = None
    if rerun_path is not None:  # the name is checked before the robot moves
        from dexfruit.data.rerun_log import RerunLog  # the recording SDK only when asked

        rerun = RerunLog(rerun_path, f"deploy-{config.seed}", robot.control_hz)
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="policy") as worker:
        for k in tqdm(range(config.episodes), desc="deploy", unit="ep", disable=not progress):
            seed = config.seed + k
            safety.reset()
            policy.reset(seed)
            obs = robot.start_episode(seed)
            if rerun is not None:
                rerun.new_episode()
            history: deque = deque([obs.as_policy_input()] * n_obs, maxlen=n_obs)

            def predict(window: list, tick: int) -> tuple[_Plan, float]:
                started = time.monotonic()
                actions = np.asarray(policy.predict_ahead(window), dtype=np.float64)
                return _Plan(tick, actions), time.monotonic() - started

            plan, latency = predict(list(history), 0)  # nothing to run before the first chunk
            latencies.append(latency)
            pending: Future | None = None
            missed, reserve, ticks, deadline = 0, 0, 0, time.monotonic()
            for tick in range(config.max_ticks):
                lateness.append(max(0.0, time.monotonic() - deadline))
                obs = robot.get_observation()  # at tick 0 too: the first chunk took a while
                history.append(obs.as_policy_input())
                if pending is not None and pending.done():
                    newer, latency = pending.result()
                    latencies.append(latency)
                    if newer.start > plan.start:
                        plan = newer
                    pending = None
                lead = 1 + math.ceil(latency / period)  # ticks a prediction needs, and one
                if pending is None and tick >= plan.start + n_action - lead:
                    pending = worker.submit(predict, list(history), tick)
                target = plan.action(tick)
                if target is None:  # the next chunk is late and the reserve spent: hold
                    missed += 1
                    target = obs.pose
                elif tick - plan.start >= n_action:
                    reserve += 1
                sent = robot.send_action(safety.check(target, obs, time.monotonic()))
                if rerun is not None:
                    rerun.step(obs.as_policy_input(), sent)
                ticks += 1
                if getattr(robot, "done", False):
                    break
                deadline += period
                time.sleep(max(0.0, deadline - time.monotonic()))
            if pending is not None:
                pending.result()  # the worker must be idle before the next episode
            info = getattr(robot, "info", {})
            episodes.append(
                {
                    "episode": k,
                    "seed": seed,
                    "ticks": ticks,
                    "missed_ticks": missed,
                    "reserve_ticks": reserve,
                    "success": bool(info.get("is_success", False)),
                    "safety_stop": None if safety.stop is None else asdict(safety.stop),
                }
            )
    if rerun is not None:
        rerun.close()
    lateness_ms = 1000 * np.asarray(lateness)
    return {
        "config": asdict(config),
        "episodes": episodes,
        "ticks": sum(e["ticks"] for e in episodes),
        "missed_ticks": sum(e["missed_ticks"] for e in episodes),
        "reserve_ticks": sum(e["reserve_ticks"] for e in episodes),
        "max_latency_ms": 1000 * max(latencies),
        "median_latency_ms": 1000 * float(np.median(latencies)),
        "tick_lateness_ms": {
            "median": float(np.median(lateness_ms)),
            "p99": float(np.percentile(lateness_ms, 99)),
            "max": float(lateness_ms.max()),
        },
        "safety_stops": [asdict(s) for s in safety.stops],
        "success_rate": float(np.mean([e["success"] for e in episodes])),
    }
