"""Configs of the data tools that the command line builds its options from; free of zarr,
pyarrow and PyAV so that `dexfruit --help` does not load them."""

from __future__ import annotations

from dataclasses import dataclass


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
