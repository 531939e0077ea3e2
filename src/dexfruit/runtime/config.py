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


@dataclass(frozen=True)
class RecordConfig:
    """How `record` stores teleoperated episodes; saved in the store's metadata."""

    episodes: int = 10
    """Episodes to keep in this run (a resumed store may already hold others)."""
    seed: int = 0
    """Seed of a new store's first episode (the simulated robot: its fruit); each further
    episode takes the next, and a resumed store goes on after its last."""
    max_ticks: int = 600
    """Ticks per episode at most (60 s at 10 Hz); an episode that runs out is kept."""
    image_size: int = 96
    """Side of the stored square wrist images (px), as `dexfruit collect` stores them;
    frames of another size are resized with `dexfruit.images.resize_square`."""
    tactile_size: int = 96
    """Side of the stored square DenseTact images and references (px)."""
    keep_failed: bool = False
    """Also keep episodes the robot reports as failed (the simulator: not placed); a real
    robot reports none, so there every episode stopped with Enter is kept."""
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    """The safety layer's limits (on by default; `dexfruit.robot.safety`)."""

    def __post_init__(self) -> None:
        if self.episodes < 1 or self.max_ticks < 1:
            raise ValueError(f"episodes and max_ticks must be at least 1, got {self}")


@dataclass(frozen=True)
class ServeConfig:
    """How `dexfruit serve` exposes a policy to a robot PC (`dexfruit.runtime.server`)."""

    host: str = "127.0.0.1"
    """Address to listen on: loopback by default, reached from the robot PC through an SSH
    tunnel; any other address needs a token (without one the server warns loudly)."""
    port: int = 8765
    """TCP port to listen on (0: the system picks a free one, printed at start)."""
    token_file: str | None = None
    """File holding the policy server's shared token (e.g. from `openssl rand -hex 32`,
    readable only by you): the server refuses requests without it, the client sends it.
    Without one, requests are not authenticated."""
    max_message_mb: float = 64.0
    """Largest message accepted, in MB, checked from its length prefix before the body is
    read (a window of 224 px images is about 1.5 MB)."""
    read_timeout_s: float = 60.0
    """Seconds a connection may stay silent, between or inside requests, before the server
    closes it (the client reconnects by itself)."""
