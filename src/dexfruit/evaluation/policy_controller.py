"""Run a trained policy in the simulated world, the way the paper's robot loop does.

Each chunk: the policy sees the last `n_obs_steps` observations and predicts a
chunk of actions; `n_action_steps` of them are executed at the control rate before
the next prediction (receding horizon, Diffusion Policy style). With
`latency_steps` > 0 the first actions of each chunk are dropped, as the paper's
loop drops actions already due by the time inference finishes (0.25 s latency at
10 Hz: 2-3 steps).
"""

from __future__ import annotations

from collections import deque

import numpy as np


class PolicyController:
    """Adapter from a `Policy` (predict on an observation history) to the controller API."""

    def __init__(self, policy, latency_steps: int = 0, action_steps: int | None = None):
        n_action = policy.config.n_action_steps if action_steps is None else action_steps
        ahead = policy.config.horizon - policy.config.n_obs_steps + 1
        if not 1 <= n_action <= ahead:
            raise ValueError(f"action_steps must be in [1, {ahead}], the actions it predicts")
        if not 0 <= latency_steps < n_action:
            raise ValueError(
                f"latency_steps must be in [0, {n_action - 1}] for chunks of {n_action} actions"
            )
        self.policy = policy
        self.latency_steps = latency_steps
        self.action_steps = n_action

    def reset(self, obs: dict, info: dict, rng: np.random.Generator | None = None) -> None:
        """Start an episode; `rng` seeds this episode's sampling noise.

        Every episode must draw its own noise: reseeding with one fixed seed made episode
        k's j-th chunk start from the same noise in every episode, so "24 fresh fruit"
        were far from 24 independent trials (docs/policy.md).
        """
        del info  # a policy sees only observations
        self.policy.reset(None if rng is None else int(rng.integers(2**63)))
        self.history: deque = deque(
            [obs] * self.policy.config.n_obs_steps, maxlen=self.policy.config.n_obs_steps
        )
        self.queue: list[np.ndarray] = []
        self.first = True

    def act(self, obs: dict, dt: float = 0.1) -> np.ndarray:
        del dt
        if not self.first:
            self.history.append(obs)
        self.first = False
        if not self.queue:
            ahead = self.policy.predict_ahead(list(self.history))
            chunk = np.asarray(ahead[: self.action_steps], dtype=np.float64)
            self.queue = list(chunk[self.latency_steps :])
        return self.queue.pop(0)
