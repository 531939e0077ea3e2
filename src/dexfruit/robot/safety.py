"""The safety layer between a policy (or a person) and a robot, on by default.

Every target passes `SafetyLayer.check` before it is sent. A target outside the workspace
box, a step faster than the speed or acceleration limits, a tactile overload, a stale camera
or pose stream, or the e-stop *stops* the robot: it holds where it is (the measured pose as
its target; an overload also opens the jaw), the stop is logged with its reason, and it
stays stopped until `reset` (the next episode). The jaw command is clipped to its limits.

The defaults sit above what the expert and the shipped policies do in the simulated world
(docs/hardware.md has the measurements), so a working policy is never stopped by them.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from dexfruit.robot.interface import Observation
from dexfruit.rotations import rot6d_to_matrix
from dexfruit.tactile import TACTILE_KEYS, tactile_energy

logger = logging.getLogger(__name__)

STOP_REASONS = ("e-stop", "stale stream", "tactile overload", "outside workspace", "too fast")
"""Why a `SafetyLayer` stops the robot, in the order they are checked."""


@dataclass(frozen=True)
class SafetyConfig:
    """Limits of the safety layer; saved beside every deployment's log."""

    workspace_low: tuple[float, float, float] = (-0.25, -0.2, 0.014)
    """Lowest tool-centre target (m, robot base frame); the simulated world's box. Set your
    own lab's: it must keep the fingers off the table and the arm clear of fixtures."""
    workspace_high: tuple[float, float, float] = (0.35, 0.2, 0.35)
    """Highest tool-centre target (m)."""
    max_speed: float = 0.5
    """Fastest target motion (m/s): a target may move at most max_speed / control_hz per
    tick from the last one sent (the expert moves at most 16 mm per tick, the shipped
    strawberry policy 27 mm)."""
    max_accel: float = 5.0
    """Largest change of that motion (m/s^2): the step may change by max_accel /
    control_hz^2 per tick."""
    max_angular_speed: float = 2.0
    """Fastest turn of the target orientation (rad/s)."""
    max_lead: float = 0.08
    """Farthest a target may lie from the measured tool position (m); the expert's lie
    within 30 mm."""
    gripper_limits: tuple[float, float] = (0.0, 1.0)
    """Jaw commands are clipped to this range (0 open, 1 closed)."""
    overload_energy: float = 12000.0
    """Contact energy (`dexfruit.tactile`, tau = 500) above which either sensor is
    overloaded: the jaw opens and the arm holds. The highest holds seen: the expert 4 800
    (large strawberries), the fixed-width grasp 5 800, the shipped strawberry policy 7 000."""
    max_age: float = 0.25
    """Oldest a camera frame or pose reading may be (s) when a target is computed from it."""


@dataclass(frozen=True)
class SafetyStop:
    """A stop: why, and what it saw."""

    reason: str
    detail: str


@dataclass
class SafetyLayer:
    """Checks each target against `SafetyConfig` at ``control_hz``; see the module doc."""

    config: SafetyConfig = field(default_factory=SafetyConfig)
    control_hz: float = 10.0
    stop: SafetyStop | None = None
    """The stop in force, if any (latched until `reset`)."""
    stops: list[SafetyStop] = field(default_factory=list)
    """Every stop since the layer was made."""
    _last: np.ndarray | None = None
    _last_step: np.ndarray | None = None
    _estop: bool = False

    def reset(self) -> None:
        """A new episode: clear the latched stop and the motion history (not the log)."""
        self.stop, self._last, self._last_step, self._estop = None, None, None, False

    def emergency_stop(self) -> None:
        """Stop at the next check, whatever the target (a key press, a button)."""
        self._estop = True

    def check(self, target: np.ndarray, observation: Observation, now: float) -> np.ndarray:
        """The target to send: ``target`` with its jaw clipped, or a hold if any limit is
        broken (then `stop` says why)."""
        target = np.asarray(target, dtype=np.float64)
        if self.stop is None:
            found = self._violation(target, observation, now)
            if found is not None:
                self.stop = found
                self.stops.append(found)
                logger.warning("safety stop: %s (%s)", found.reason, found.detail)
        if self.stop is not None:
            return self._hold(observation, open_jaw=self.stop.reason == "tactile overload")
        low, high = self.config.gripper_limits
        safe = target.copy()
        safe[9] = np.clip(safe[9], low, high)
        if self._last is not None:
            self._last_step = safe[:3] - self._last[:3]
        self._last = safe
        return safe

    def _violation(self, target: np.ndarray, obs: Observation, now: float) -> SafetyStop | None:
        c, hz = self.config, self.control_hz
        if self._estop:
            return SafetyStop("e-stop", "the emergency stop was pressed")
        if not np.all(np.isfinite(target)):
            return SafetyStop("outside workspace", f"target is not finite: {target}")
        ages = obs.age(now)
        stale = {k: a for k, a in ages.items() if a > c.max_age}
        if stale:
            worst = max(stale, key=stale.get)
            return SafetyStop("stale stream", f"{worst} is {stale[worst] * 1000:.0f} ms old")
        for key in TACTILE_KEYS:
            energy = float(tactile_energy(obs.tactile[key], obs.references[key]))
            if energy > c.overload_energy:
                return SafetyStop("tactile overload", f"{key} energy {energy:.0f}")
        low, high = np.asarray(c.workspace_low), np.asarray(c.workspace_high)
        position = target[:3]
        if np.any(position < low) or np.any(position > high):
            return SafetyStop("outside workspace", f"target {np.round(position, 3)} m")
        lead = float(np.linalg.norm(position - obs.pose[:3]))
        if lead > c.max_lead:
            return SafetyStop("too fast", f"target {lead * 1000:.0f} mm from the measured pose")
        if self._last is not None:
            step = position - self._last[:3]
            if np.linalg.norm(step) > c.max_speed / hz + 1e-9:
                return SafetyStop("too fast", f"target moved {np.linalg.norm(step) * 1000:.0f} mm")
            if self._last_step is not None:
                change = float(np.linalg.norm(step - self._last_step))
                if change > c.max_accel / hz**2 + 1e-9:
                    return SafetyStop("too fast", f"step changed by {change * 1000:.0f} mm")
            turn = _angle(rot6d_to_matrix(self._last[3:9]), rot6d_to_matrix(target[3:9]))
            if turn > c.max_angular_speed / hz + 1e-9:
                return SafetyStop("too fast", f"target turned {np.degrees(turn):.1f} deg")
        return None

    def _hold(self, obs: Observation, open_jaw: bool) -> np.ndarray:
        hold = np.asarray(obs.pose, dtype=np.float64).copy()
        if open_jaw:
            hold[9] = self.config.gripper_limits[0]
        return hold


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    """Rotation angle (rad) between two rotation matrices."""
    cos = (np.trace(a.T @ b) - 1.0) / 2.0
    return float(np.arccos(np.clip(cos, -1.0, 1.0)))
