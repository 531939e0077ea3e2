"""Configs of the data tools that the command line builds its options from; free of zarr,
pyarrow and PyAV so that `dexfruit --help` does not load them."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class LeRobotExportConfig:
    """How `dexfruit data export-lerobot` writes a dataset; saved in meta/info.json."""

    fps: float | None = None
    """Frames per second of the dataset; None = the store's control rate (10 Hz)."""
    crf: int = 10
    """H.264 constant rate factor: lower keeps more detail (0 = lossless). LeRobot's AV1
    default is 30; the tactile difference image needs the fine detail (at 96 px, 10 keeps
    frames within ~1.2 grey levels and the contact energy within ~1 %; docs/episode-store.md)."""
    pix_fmt: str = "yuv444p"
    """Pixel format: yuv444p keeps full colour resolution (yuv420p halves it and doubles the
    error on 96 px frames, but plays in every browser)."""
    gop: int = 2
    """Frames between key frames: 2, as LeRobot, so a random frame decodes quickly."""
    robot_type: str = "dexfruit_sim_xarm7"
    """The embodiment named in info.json."""
    overwrite: bool = False
    """Replace an existing export."""


@dataclass(frozen=True)
class HDF5ImportConfig:
    """How recordings are converted; saved in the store's ``import`` attribute."""

    size: int = 224
    """Side of the square images in the store (the paper's 224; 96 for CPU runs); images
    are resized with the policy's own resize."""
    every: int = 1
    """Keep every n-th step (3 turns the 30 Hz recordings into the paper's 10 Hz)."""
    source_hz: float = 30.0
    """Rate at which the recordings were made."""
    gripper_units: Literal["auto", "xarm", "unit"] = "auto"
    """"xarm": raw 0-850 with 850 = open; "unit": [0, 1] with 0 = open; "auto": xarm
    when any value of the file exceeds 1.5."""
    fruit: str | None = None
    """Fruit kind of the recordings, if known."""
    size_class: str | None = None
    """Fruit size class of the recordings ("small", "medium", "large"), if known."""
