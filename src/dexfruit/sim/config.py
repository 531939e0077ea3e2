"""The simulated world's configs, apart from the code that runs it.

They import nothing heavy, so `dexfruit --help` can build its options from their fields
and docstrings (`dexfruit.options`) without loading MuJoCo.
"""

from __future__ import annotations

from dataclasses import dataclass

SPEED_SPREAD = 0.04
"""The demonstrator's per-episode speed spread (m/s) around `GraspConfig.speed`."""

#: Largest `WorldConfig.start_spread` (m): the start square's half-width (50 mm) less the
#: pedestal post's radius (14 mm) and a margin, so the pedestal stays on the square.
START_SPREAD_MAX = 0.035


@dataclass(frozen=True)
class WorldConfig:
    """Settings of the simulated world (saved with every artefact made from it)."""

    image_size: int = 96
    """Wrist camera image side (pixels); the paper resizes to 224."""
    tactile_size: int = 96
    """DenseTact image side (pixels); the paper uses 224."""
    control_hz: float = 10.0
    """Policy / controller rate (paper: ~10 Hz)."""
    max_linear_speed: float = 0.25
    """Fastest the wrist follows its target (m/s), like the arm's trajectory limit."""
    max_linear_accel: float = 1.5
    """Wrist acceleration limit (m/s^2): speed ramps instead of jumping."""
    max_angular_speed: float = 2.0
    """Fastest the wrist turns towards its target (rad/s)."""
    damage_every: int = 10
    """Physics steps between damage updates (every 20 ms: contact forces change on a
    ~30 ms time scale here)."""
    tactile_noise: bool = True
    """Per-frame sensor noise on the DenseTact images."""
    catalogue_path: str | None = None
    """Fruit catalogue file; None = the bundled one."""
    tactile_config: str | None = None
    """DenseTact appearance file (TOML; `dexfruit tactile calibrate` fits one to a real
    sensor); None = the default synthesis. Its resolution and dome radius are the world's
    (`tactile_size`, the catalogue's sensor)."""
    start_spread: float = 0.0
    """Half-width (m) of the square, centred in the white start square, in which each reset
    places the pedestal and its fruit (uniformly). 0 = always the centre, as in the paper
    (which fixed the fruit's place so that touch alone could find it); e.g. 0.03 makes a
    world where only vision tells where the fruit is."""

    def __post_init__(self) -> None:
        from dexfruit.data.store import MIN_IMAGE_SIDE  # zarr: not needed to read a config

        if min(self.image_size, self.tactile_size) < MIN_IMAGE_SIDE:
            raise ValueError(
                f"image sizes must be at least {MIN_IMAGE_SIDE} px, got {self.image_size} "
                f"(wrist) and {self.tactile_size} (tactile)"
            )
        if not self.start_spread >= 0.0 or self.start_spread > START_SPREAD_MAX:
            raise ValueError(
                f"start_spread must be in [0, {START_SPREAD_MAX}] m (the pedestal stays on the "
                f"start square), got {self.start_spread}"
            )


@dataclass(frozen=True)
class CollectConfig:
    """How `dexfruit collect` records demonstrations; saved in the store's metadata."""

    fruit: str = "strawberry"
    """Fruit kind of the catalogue."""
    sizes: tuple[str, ...] = ()
    """Size classes to draw from (uniformly); empty = all of the kind's classes."""
    episodes: int = 150
    """Episodes to keep (successful ones unless keep_failed)."""
    seed: int = 0
    """Seed of the first attempt; attempt k uses seed + k (fruit, start pose, noise)."""
    image_size: int = 96
    """`WorldConfig.image_size`."""
    tactile_size: int = 96
    """`WorldConfig.tactile_size`."""
    keep_failed: bool = False
    """Also store failed demonstrations (flagged in meta/episode_success)."""
    max_steps: int = 200
    """Step limit per episode (10 Hz)."""
    max_attempts_factor: float = 2.0
    """Give up after this many attempts per requested episode."""
    action_noise: float = 0.0
    """Std (m) of the smooth noise added to the executed wrist position (DART), on every
    axis (along the jaw only while it is open); the recorded action stays the expert's
    command, so demos teach a cloned policy to recover from its own drift (DART; e.g.
    0.004). 0 = plain demos."""
    start_spread: float = 0.0
    """Half-width (m) of where each reset places the pedestal and fruit (`WorldConfig`);
    0 = the paper's fixed place."""
    tactile_config: str | None = None
    """DenseTact appearance file (`WorldConfig.tactile_config`); None = the default."""
    noise_time_constant: float = 0.5
    """Correlation time (s) of that noise: slow drifts like a policy's, not jitter."""
    gripper_noise: float = 0.0
    """Std (closure units, 1 = closed) of smooth noise on the executed jaw command while
    no sensor feels contact; the recorded action stays the expert's (e.g. 0.03). 0 = none."""
    gripper_pause_rate: float = 0.0
    """Chance per step, while no sensor feels contact, that the executed jaw command
    stalls for 1-4 steps (e.g. 0.1), so demos show a jaw left short of the fruit and the
    expert closing on from there. 0 = never."""
    early_close_rate: float = 0.0
    """Share of episodes whose executed jaw closes early, during the descent, to a random
    30-90 % of the closure at which it would touch that fruit, while the recorded action
    keeps the expert's open jaw: demos then show a policy that closed too soon above the
    fruit to open and go on down (cloned policies stall there; docs/policy.md; e.g. 0.3).
    0 = never."""
    hold_noise: float = 0.0
    """Std (m) of smooth vertical noise on the executed wrist while the jaw closes on and
    squeezes the fruit on its cradle (the expert's close and squeeze phases); the recorded
    action stays the expert's, which holds the grasp height. Without it no demo shows a
    wrist that sank while squeezing going back up, and cloned policies sink there and
    wedge large berries out of the jaw (docs/policy.md; e.g. 0.0015). 0 = none."""
    speed_spread: float = SPEED_SPREAD
    """Half-width (m/s) of the per-episode spread of the expert's wrist speed around its
    default (0 = one speed). The window cannot show it, yet a policy cloned from demos
    without it failed in closed loop (`Variability`)."""

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"episodes must be at least 1, got {self.episodes}")
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be at least 1, got {self.max_steps}")
        for name in ("action_noise", "gripper_noise", "hold_noise"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("gripper_pause_rate", "early_close_rate"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")


MIN_SCAN_FRAMES = 3
"""Fewest views from which a reconstruction can triangulate anything."""
MIN_SCAN_SIZE = 32
"""Smallest image side (px) on which a fruit still covers more than a few pixels."""
MAX_SCAN_SIZE = 4096
"""Largest scan image side (px): MuJoCo's offscreen buffer cannot be made much larger."""


@dataclass(frozen=True)
class ScanConfig:
    """How `dexfruit scan` films a fruit on a turntable."""

    frames: int = 120
    """Frames over one 360-degree orbit (the paper's captures: 60-200)."""
    image_size: int = 256
    """Image side (pixels)."""
    fovy_deg: float = 40.0
    """Vertical field of view of the scanning camera (a webcam: ~40-60 deg)."""
    distance_lengths: float = 2.5
    """Orbit radius in fruit lengths."""
    elevation_deg: tuple[float, float] = (-20.0, 35.0)
    """The orbit's lowest and highest elevation; it rises and falls twice per turn."""
    backdrop_rgb: tuple[float, float, float] = (0.92, 0.92, 0.9)

    def __post_init__(self) -> None:
        if self.frames < MIN_SCAN_FRAMES:
            raise ValueError(f"a scan needs at least {MIN_SCAN_FRAMES} frames, got {self.frames}")
        if not MIN_SCAN_SIZE <= self.image_size <= MAX_SCAN_SIZE:
            raise ValueError(
                f"scan images must be {MIN_SCAN_SIZE}-{MAX_SCAN_SIZE} px, got {self.image_size}"
            )
