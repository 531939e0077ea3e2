"""Configs of the robot loops, apart from the loops (light, for the command line)."""

from __future__ import annotations

from dataclasses import dataclass, field

from dexfruit.robot.safety import SafetyConfig


@dataclass(frozen=True)
class DeployConfig:
    """How `deploy` runs a policy; saved beside its log."""

    episodes: int = 1
    """Episodes to run; episode k seeds the policy's sampling noise (and the simulated
    robot's fruit) with seed + k."""
    seed: int = 1000
    """Seed of the first episode (1000+: no shipped policy's demos used them)."""
    max_ticks: int = 200
    """Ticks per episode at most (20 s at 10 Hz)."""
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    """The safety layer's limits (on by default; `dexfruit.robot.safety`)."""
