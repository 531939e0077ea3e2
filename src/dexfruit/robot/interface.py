"""What every robot DexFruit drives offers, simulated or real.

Shaped like LeRobot's `Robot` and `Teleoperator` (connect / get_observation / send_action
returning the action actually sent / disconnect; get_action), so a LeRobot plugin could wrap
one later. Code above this interface cannot tell which robot it drives.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from dexfruit.rotations import POSE_DIM
from dexfruit.tactile import TACTILE_KEYS, reference_key

STREAMS = ("wrist_rgb", *TACTILE_KEYS, "pose")
"""The streams of an observation, each with its own capture time."""


@dataclass(frozen=True)
class Observation:
    """One control tick's view of the robot: the wrist RGB frame, both DenseTact frames
    with their episode references, the measured 10-D pose, and when each stream was
    captured (seconds on `time.monotonic`'s clock), so staleness is checked, not assumed."""

    wrist_rgb: np.ndarray
    """(H, W, 3) uint8."""
    tactile: dict[str, np.ndarray]
    """`TACTILE_KEYS` -> (H, W, 3) uint8 frame."""
    references: dict[str, np.ndarray]
    """`TACTILE_KEYS` -> the sensor's undeformed frame, taken at the episode's start."""
    pose: np.ndarray
    """(10,) measured tool xyz (m), 6-D rotation, jaw closure (0 open, 1 closed)."""
    stamps: dict[str, float] = field(default_factory=dict)
    """`STREAMS` -> capture time (s, monotonic)."""

    def __post_init__(self) -> None:
        if self.pose.shape != (POSE_DIM,):
            raise ValueError(f"pose must be ({POSE_DIM},), got {self.pose.shape}")
        missing = [k for k in TACTILE_KEYS if k not in self.tactile or k not in self.references]
        if missing:
            raise ValueError(f"an observation needs tactile frames and references for {missing}")

    def as_policy_input(self) -> dict[str, np.ndarray]:
        """The dict a policy and the episode store take (`wrist_rgb`, `tactile_*`,
        `tactile_*_ref`, `pose`), the same keys the simulator's env returns."""
        out = {"wrist_rgb": self.wrist_rgb, "pose": self.pose}
        for key in TACTILE_KEYS:
            out[key] = self.tactile[key]
            out[reference_key(key)] = self.references[key]
        return out

    def age(self, now: float) -> dict[str, float]:
        """Seconds since each stream was captured."""
        return {stream: now - stamp for stream, stamp in self.stamps.items()}


@runtime_checkable
class Robot(Protocol):
    """A robot at 10 Hz: absolute 10-D targets in, observations out."""

    control_hz: float

    @property
    def is_connected(self) -> bool: ...

    def connect(self) -> None: ...

    def start_episode(self, seed: int | None = None) -> Observation:
        """Begin an episode (the simulator: a new fruit; hardware: the arm at its start
        pose); the tactile references are taken here."""
        ...

    def get_observation(self) -> Observation: ...

    def send_action(self, action: np.ndarray) -> np.ndarray:
        """Command the 10-D absolute target; returns what was actually sent (after the
        robot's own clipping)."""
        ...

    def disconnect(self) -> None: ...


class StaleFrameError(RuntimeError):
    """A camera's newest frame is older than the caller allows: act on nothing rather than
    on an old picture."""


@dataclass(frozen=True)
class Frame:
    """One camera image and when it was captured."""

    image: np.ndarray
    """(H, W, 3) uint8 RGB."""
    stamp: float
    """Capture time (s, `time.monotonic`'s clock)."""


@runtime_checkable
class Camera(Protocol):
    """A camera, shaped like LeRobot's: `read` waits for the next frame, `read_latest`
    returns the newest one at once and raises `StaleFrameError` when it is older than
    ``max_age`` seconds."""

    @property
    def is_connected(self) -> bool: ...

    def connect(self) -> None: ...

    def read(self) -> Frame: ...

    def read_latest(self, max_age: float) -> Frame: ...

    def disconnect(self) -> None: ...


@runtime_checkable
class Teleoperator(Protocol):
    """A person's (or a scripted stand-in's) commands: the next 10-D target, or None when
    there is nothing new (hold)."""

    def get_action(self, observation: Observation) -> np.ndarray | None: ...
