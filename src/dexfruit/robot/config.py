"""Configs of the hardware adapters, apart from the adapters (light, for the command line:
building `dexfruit --help` loads no SDK, torch or OpenCV)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class XArmConfig:
    """How the xArm7 is reached and driven; saved beside every hardware run's log."""

    ip: str = "192.168.1.185"
    """The controller's IP address (UFactory's example address; xArm Studio shows yours)."""
    mode: Literal[7, 1] = 7
    """Control mode: 7 online Cartesian trajectory (each target replaces the last and is
    reached at speed and acceleration below; the paper's driver) or 1 servo (each target is
    executed at once, meant for streaming at ~100 Hz, not for 10 Hz policy targets)."""
    speed: float = 50.0
    """Tool speed of each move (mm/s; the paper's driver used 50). Also the start pose's."""
    acceleration: float = 1000.0
    """Tool acceleration of each move (mm/s^2)."""
    gripper_speed: float = 2000.0
    """xArm gripper speed (r/min, the SDK's unit; 1000-5000)."""
    gripper_open: int = 850
    """Gripper position (pulses) for jaw 0, open."""
    gripper_closed: int = 0
    """Gripper position (pulses) for jaw 1, closed; jaw g is sent as open + (closed - open) g."""
    start_pose: tuple[float, ...] = (300.0, 0.0, 200.0, 180.0, 0.0, 0.0)
    """Where each episode starts: x, y, z (mm), roll, pitch, yaw (degrees), as xArm Studio
    shows them; the default points the tool down 30 cm in front of the base. It must lie
    inside the safety workspace box."""
    tcp_offset: tuple[float, ...] | None = None
    """Tool-centre offset from the flange, x, y, z (mm), roll, pitch, yaw (degrees), set with
    set_tcp_offset at connect; None keeps the controller's (set it in xArm Studio)."""
    boundary_margin: float = 0.02
    """How far (m) the controller's TCP boundary lies outside the safety workspace box, so
    the software stop (a hold) comes first and the controller's (error 35) is the backstop."""
    move_timeout: float = 30.0
    """Longest wait (s) for the start-pose move and for the gripper to open."""
    control_hz: float = 10.0
    """Control rate (Hz): the rate the policies were trained at (the paper's 10 Hz)."""
    image_size: int = 96
    """Side (px) every wrist frame is resized to (`dexfruit.images.resize_square`, the resize
    of recording, import, training and inference): the size the policy's demos were stored
    at, 96 for the shipped models."""
    tactile_size: int = 96
    """Side (px) every DenseTact frame and reference is resized to."""
    dry_run: bool = False
    """Connect read-only: read the pose and the cameras, send nothing that moves or enables
    the arm, and print each command that would have been sent (SDK units)."""
