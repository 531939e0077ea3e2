"""The one typed configuration of a DexFruit diffusion policy, saved with every checkpoint.

Two profiles: `paper` reproduces the paper's code (Section IV-A and the authors' UMI
fork: resnet34 wrist + resnet18 tactile at 224 px, U-Net [256, 512, 1024], DDIM 50/16);
`cpu` is a small model that trains on ~50-100 demonstrations in minutes on a laptop CPU.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from dexfruit.options import add_field, add_fields, fields_from_args
from dexfruit.privileged import FRUIT_STATE_DIM
from dexfruit.rotations import POSE_DIM
from dexfruit.tactile import GAIN, TAU

Variant = Literal["vision", "touch", "vision_touch", "dexfruit", "state"]
Gate = Literal["image", "features", "learned"]
PredictionType = Literal["epsilon", "sample", "v_prediction"]
PREDICTION_TYPES: tuple[str, ...] = ("epsilon", "sample", "v_prediction")
VARIANTS: tuple[str, ...] = ("vision", "touch", "vision_touch", "dexfruit", "state")
"""The paper's four rows, then `state`: the low-dimensional reference on privileged
simulator state (fruit grasp point and bottom, contact energies, pose), which runs only in
the simulator and tells perception's share of a failure from the actions' and the loop's."""
GATES: tuple[str, ...] = ("image", "features", "learned")
N_TACTILE = 2
"""Sensors per gripper (left, right); one shared encoder sees both."""


@dataclass
class PolicyConfig:
    """Everything that defines a policy, its training run and its preprocessing."""

    variant: Variant = "dexfruit"
    """Which observations condition the policy: wrist only, tactile only, both, or both
    with the vision switch (the paper's method); or privileged state (`state`)."""
    gate: Gate = "image"
    """dexfruit only. "image": wrist image blanked before normalisation at steps in contact
    (the paper); "features": wrist features zeroed instead; "learned": a small network on
    the contact energies scales the wrist features (the paper's future work)."""
    profile: str = "paper"
    """Name of the profile the config was built from (informational)."""

    # -- observations ---------------------------------------------------------------
    image_size: int = 224
    """Side (px) every image is resized to by `preprocess.preprocess_frames`."""
    n_obs_steps: int = 2
    horizon: int = 16
    n_action_steps: int = 8
    relative_dims: tuple[int, ...] = ()
    """Action dimensions the network predicts relative to the latest measured pose of the
    observation window (UMI's relative trajectory), e.g. (0, 1, 2, 9) for the wrist position
    and the jaw: a hold then reads "stay where the jaw is" instead of an absolute closure
    that must match the fruit's width to 0.01. Empty: all absolute (the paper, Diffusion
    Policy). The policy still outputs absolute actions."""
    tactile_gain: float = GAIN
    """Gain on the grey-level difference image (dexfruit.tactile)."""
    tau: float = TAU
    """Contact threshold on dexfruit.tactile's energy, normalised to 224x224 pixels so it
    holds at any resolution (resolution-independent: mean(g^2) >= tau / 50176)."""

    # -- encoders ---------------------------------------------------------------------
    wrist_encoder: str = "resnet34"
    """timm model name (never pretrained)."""
    tactile_encoder: str = "resnet18"
    """timm model name; one network shared by both sensors."""
    encoder_width: int = 64
    """Channels of the first ResNet stage (64 = standard; stages double it)."""
    feature_dim: int = 512
    """Per-frame feature size from 8-head attention pooling of the stride-32 map."""
    pool_heads: int = 8

    # -- noise network ------------------------------------------------------------------
    down_dims: tuple[int, ...] = (256, 512, 1024)
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 128

    # -- diffusion ------------------------------------------------------------------------
    num_train_timesteps: int = 50
    num_inference_steps: int = 16
    beta_schedule: str = "squaredcos_cap_v2"
    clip_sample: bool = True
    set_alpha_to_one: bool = True
    prediction_type: PredictionType = "epsilon"
    """What the U-Net outputs: the noise (Diffusion Policy, the paper), the clean chunk
    ("sample") or the velocity ("v_prediction"); training and sampling both follow it."""
    input_perturbation: float = 0.1
    """Extra noise on the training noise target's input (Ning et al. 2023), as the paper."""

    # -- optimisation -------------------------------------------------------------------
    lr: float = 3e-4
    """Peak learning rate of AdamW (cosine schedule after the warm-up)."""
    betas: tuple[float, float] = (0.95, 0.999)
    weight_decay: float = 1e-6
    warmup_steps: int = 2000
    """Optimiser steps of linear learning-rate warm-up."""
    batch_size: int = 128
    """Training windows per optimiser step."""
    epochs: int = 1000
    """Passes over the training windows."""
    seed: int = 42
    """Seeds the weights, the split, the batches and the noise of every epoch."""
    ema_power: float = 0.75
    ema_inv_gamma: float = 1.0
    ema_max_decay: float = 0.9999
    val_ratio: float = 0.1
    num_workers: int = 0
    """DataLoader worker processes (0: load in the training process)."""
    frame_cache_mb: float = 4096
    """Training keeps each split's preprocessed observation frames in RAM when they fit in
    this many MB (0: never), so a batch is a gather instead of decoding and preprocessing
    every window again. The cpu profile's 160 demos take ~1.1 GB; the paper's 224 px frames
    ~1 MB each. Larger stores are read frame by frame, as with 0."""
    checkpoint_every: int = 50
    """Epochs between numbered checkpoints (`last` is written every epoch)."""
    val_every: int = 1

    # -- augmentation (training only) -------------------------------------------------
    augment: bool = True
    crop_ratio: float = 0.95
    rotation_deg: float = 5.0
    color_jitter: tuple[float, float, float, float] = (0.3, 0.4, 0.5, 0.08)
    """Brightness, contrast, saturation, hue; wrist image only."""

    extra: dict[str, Any] = field(default_factory=dict)
    """Free-form notes (e.g. the command that made the run); never read by the code."""

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {self.variant!r}")
        if self.gate not in GATES:
            raise ValueError(f"gate must be one of {GATES}, got {self.gate!r}")
        if self.prediction_type not in PREDICTION_TYPES:
            raise ValueError(
                f"prediction_type must be one of {PREDICTION_TYPES}, got {self.prediction_type!r}"
            )
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError(
                f"epochs and batch_size must be at least 1, got {self.epochs} and {self.batch_size}"
            )
        if not 1 <= self.n_obs_steps <= self.horizon or self.n_action_steps < 1:
            raise ValueError("need 1 <= n_obs_steps <= horizon and n_action_steps >= 1")
        if self.n_obs_steps - 1 + self.n_action_steps > self.horizon:
            raise ValueError("n_obs_steps - 1 + n_action_steps must fit in the horizon")
        if self.horizon % (2 ** (len(self.down_dims) - 1)):
            raise ValueError("horizon must be divisible by 2**(len(down_dims) - 1)")
        if self.image_size % 32:
            raise ValueError("image_size must be a multiple of 32 (stride-32 feature map)")
        self.down_dims = tuple(int(d) for d in self.down_dims)
        self.relative_dims = tuple(sorted({int(d) for d in self.relative_dims}))
        if any(not 0 <= d < POSE_DIM for d in self.relative_dims):
            raise ValueError(f"relative_dims must lie in [0, {POSE_DIM}), got {self.relative_dims}")
        self.betas = (float(self.betas[0]), float(self.betas[1]))
        self.color_jitter = tuple(float(v) for v in self.color_jitter)  # type: ignore[assignment]

    # -- derived --------------------------------------------------------------------------
    @property
    def uses_wrist(self) -> bool:
        return self.variant not in ("touch", "state")

    @property
    def uses_tactile(self) -> bool:
        """Whether tactile *images* condition the policy (`state` reads their energies)."""
        return self.variant not in ("vision", "state")

    @property
    def uses_state(self) -> bool:
        return self.variant == "state"

    @property
    def gated(self) -> str | None:
        """The gate in force, or None for variants without the vision switch."""
        return self.gate if self.variant == "dexfruit" else None

    @property
    def global_cond_dim(self) -> int:
        """Wrist feats per obs step + pose per obs step + tactile feats per sensor and step
        (`state`: pose, fruit state and log contact energy per step)."""
        dim = self.n_obs_steps * POSE_DIM
        if self.uses_state:
            dim += self.n_obs_steps * (FRUIT_STATE_DIM + N_TACTILE)
        if self.uses_wrist:
            dim += self.n_obs_steps * self.feature_dim
        if self.uses_tactile:
            dim += self.n_obs_steps * N_TACTILE * self.feature_dim
        return dim

    # -- serialisation -----------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, record: dict[str, Any]) -> PolicyConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(record) - names)
        if unknown:
            raise ValueError(f"unknown PolicyConfig fields {unknown}")
        return cls(**record)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> PolicyConfig:
        return cls.from_dict(json.loads(Path(path).read_text()))


def paper_config(**overrides: Any) -> PolicyConfig:
    """The paper's settings (224 px, batch 128, 1000 epochs, 2000 warm-up steps)."""
    return PolicyConfig(**({"profile": "paper"} | overrides))


def cpu_config(**overrides: Any) -> PolicyConfig:
    """The shipped policies' recipe, for a 2-core CPU: 64 px, narrow ResNet-10t encoders,
    64-D features, a U-Net that predicts the clean chunk (x0) with the jaw relative to the
    measured jaw, 8 epochs (epoch times in BENCHMARKS.md)."""
    settings: dict[str, Any] = {
        "profile": "cpu",
        "image_size": 64,
        "wrist_encoder": "resnet10t",
        "tactile_encoder": "resnet10t",
        "encoder_width": 8,
        "feature_dim": 64,
        "pool_heads": 4,
        "down_dims": (64, 128, 256),
        "num_inference_steps": 8,
        # x0, not the noise: at this training budget the noise-predicting head samples
        # chunks ~25 mm off and picks 1/72 on privileged state, x0 ~7 mm and 64/72
        # (docs/policy.md, "x0 prediction").
        "prediction_type": "sample",
        # The jaw as a change from the measured jaw: a hold then reads "stay where the jaw
        # is", and small fruit no longer slip from a closure that wobbles between chunks
        # (docs/policy.md, "Recovery demos and a relative jaw").
        "relative_dims": (9,),
        "batch_size": 32,
        "warmup_steps": 100,
        "epochs": 8,
        "checkpoint_every": 2,
    }
    return PolicyConfig(**(settings | overrides))


PROFILES = {"paper": paper_config, "cpu": cpu_config}


def make_config(profile: str = "cpu", **overrides: Any) -> PolicyConfig:
    """Config of a named profile with field overrides (e.g. ``variant="touch"``)."""
    if profile not in PROFILES:
        raise ValueError(f"profile must be one of {sorted(PROFILES)}, got {profile!r}")
    return PROFILES[profile](**overrides)


DEFAULT_PROFILE = "cpu"
"""What `dexfruit train` builds on when no --profile is given."""
PROFILE_OPTIONS = ("epochs", "batch_size", "num_workers", "seed", "lr", "warmup_steps")
"""Fields `dexfruit train` can override; unset, each is its profile's."""


def _profiles_say(name: str) -> str:
    values = ", ".join(f"{p} {getattr(make_config(p), name)}" for p in sorted(PROFILES))
    return f"Default: the profile's ({values})."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``dexfruit train`` options (also ``python -m dexfruit.policy.train``), made
    from `PolicyConfig`'s fields (`dexfruit.options`).

    Kept here, free of torch, so ``dexfruit --help`` stays fast.
    """
    parser.add_argument("--data", required=True, help="episode store (.zarr) to train on")
    add_fields(parser, PolicyConfig, ("variant", "gate"))
    parser.add_argument("--profile", choices=sorted(PROFILES), default=DEFAULT_PROFILE)
    parser.add_argument("--out", required=True, help="run directory (checkpoints, tb, csv)")
    for name in PROFILE_OPTIONS:
        add_field(parser, PolicyConfig, name, default=None, note=_profiles_say(name))
    add_field(
        parser,
        PolicyConfig,
        "relative_dims",
        nargs="*",
        metavar="DIM",
        default=None,
        note=_profiles_say("relative_dims") + " Give none for all absolute.",
    )
    add_field(
        parser, PolicyConfig, "prediction_type", default=None, note=_profiles_say("prediction_type")
    )
    parser.add_argument("--resume", action="store_true", help="continue from OUT/checkpoints/last")
    parser.add_argument(
        "--init-from",
        metavar="RUN_DIR",
        help="warm start: begin from another run's EMA weights (same variant and network) "
        "with a fresh optimiser and schedule and normalisers fitted on --data, e.g. to "
        "fine-tune on a larger store; --gate may differ (a learned gate starts fresh)",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def overrides_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """The `PolicyConfig` fields the `add_arguments` options set (the profile is chosen
    apart, by ``args.profile``)."""
    values = fields_from_args(PolicyConfig, args)
    values.pop("profile", None)
    return values
