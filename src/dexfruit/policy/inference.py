"""`Policy`: a loaded checkpoint that maps env observation dicts to action chunks."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dexfruit.policy.checkpoint import check_fingerprint, load_model
from dexfruit.policy.model import DiffusionPolicy
from dexfruit.policy.preprocess import collate, preprocess_frames, stack_observations
from dexfruit.rotations import POSE_DIM


class Policy:
    """Inference wrapper: EMA weights, eval mode (augmentation off), no gradients.

    ``predict(obs_history)`` takes the env's observation dicts (keys ``wrist_rgb``,
    ``tactile_left``, ``tactile_right``, ``tactile_left_ref``, ``tactile_right_ref``
    (uint8 HxWx3 RGB) and ``pose`` (10,)) and returns the ``n_action_steps`` actions to
    execute, (n_action_steps, 10) float64 in real units.

    ``samples`` > 1 draws that many chunks per call and returns their element-wise median:
    the median of K draws keeps the distribution's mode when a few samples stray to another
    phase of the task (as the noise-predicting head's did by up to 4 cm; BENCHMARKS.md).

    ``device`` runs the network there (``"cuda"`` for the paper-size policy on a GPU).
    The sampling noise is always drawn on the CPU, so a seed gives the same actions on every
    device, to float rounding.
    """

    def __init__(
        self,
        model: DiffusionPolicy,
        fingerprint: Mapping[str, Any] | None = None,
        seed: int = 0,
        fast: bool = True,
        samples: int = 1,
        device: str | torch.device = "cpu",
    ) -> None:
        if samples < 1:
            raise ValueError(f"samples must be at least 1, got {samples}")
        try:
            self.device = torch.device(device)
        except RuntimeError as err:  # e.g. "gpu": torch's message lists the valid names
            raise ValueError(f"unknown torch device {str(device)!r}: {err}") from err
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError(f"device {str(device)!r} asked for, but torch sees no CUDA GPU here")
        self.samples = samples
        self.model = model.to(self.device).eval().requires_grad_(False)
        self.model.cache_blank_features = True  # weights are frozen from here on
        self.config = model.config
        self.fingerprint = dict(fingerprint) if fingerprint else None
        self.fast = fast
        self.generator = torch.Generator()
        self.reset(seed)

    @classmethod
    def load(
        cls,
        path: str | Path,
        variant: str | None = None,
        seed: int = 0,
        fast: bool = True,
        samples: int = 1,
        device: str | torch.device = "cpu",
    ) -> Policy:
        """Load a checkpoint directory (or a run's ``checkpoints/last``) with EMA weights.

        ``variant``, when given, must match the checkpoint's (else `CheckpointError`).
        """
        model, meta = load_model(path, variant=variant)
        fingerprint = meta.get("fingerprint")
        return cls(model, fingerprint, seed=seed, fast=fast, samples=samples, device=device)

    def reset(self, seed: int | None = None) -> None:
        """Start of an episode: reseed the sampling noise (same seed -> same actions).

        Without a seed the last one is used again; give every episode its own
        (`PolicyController.reset` does) so trials are independent.
        """
        if seed is not None:
            self.seed = seed
        self.generator.manual_seed(self.seed)

    def check_observation(self, obs: Mapping[str, Any]) -> None:
        """Fail clearly when an observation's keys/shapes differ from the training data."""
        if self.fingerprint is None:
            return
        keys = {
            k: {"dtype": str(np.asarray(v).dtype), "shape": list(np.shape(v))}
            for k, v in obs.items()
        }
        for key, spec in keys.items():  # the env's float64 vectors are the store's float32
            trained = self.fingerprint["keys"].get(key, {}).get("dtype", "")
            if np.dtype(spec["dtype"]).kind == "f" and trained.startswith("float"):
                spec["dtype"] = trained
        check_fingerprint(self.fingerprint, keys)

    def batch(self, obs_history: Sequence[Mapping[str, np.ndarray]]) -> dict[str, torch.Tensor]:
        """Model inputs for one observation history (through `preprocess_frames`)."""
        self.check_observation(obs_history[-1])
        frames = stack_observations(obs_history, self.config)
        batch = collate([preprocess_frames(frames, self.config)])
        return {key: value.to(self.device) for key, value in batch.items()}

    def predict_chunk(
        self, obs_history: Sequence[Mapping[str, np.ndarray]], noise: torch.Tensor | None = None
    ) -> np.ndarray:
        """The whole predicted horizon, (horizon, 10) float64 in real units.

        ``noise``: (samples, horizon, 10) initial noise (drawn from the policy's generator
        when None); with several samples the result is their element-wise median.
        """
        shape = (self.samples, self.config.horizon, POSE_DIM)
        if noise is None:
            noise = torch.randn(shape, generator=self.generator)
        with torch.inference_mode():
            actions = self.model.sample(
                self.batch(obs_history), noise.to(self.device), fast=self.fast
            )
        return np.median(actions.cpu().double().numpy(), axis=0)

    def predict_ahead(
        self, obs_history: Sequence[Mapping[str, np.ndarray]], noise: torch.Tensor | None = None
    ) -> np.ndarray:
        """Every predicted action from now on: horizon steps ``n_obs_steps - 1`` to the end,
        (horizon - n_obs_steps + 1, 10). A real-time loop executes the first
        ``n_action_steps`` and keeps the rest as a reserve while the next chunk is late."""
        return self.predict_chunk(obs_history, noise)[self.config.n_obs_steps - 1 :]

    def predict(
        self, obs_history: Sequence[Mapping[str, np.ndarray]], noise: torch.Tensor | None = None
    ) -> np.ndarray:
        """Actions to execute now: the first ``n_action_steps`` of `predict_ahead`."""
        return self.predict_ahead(obs_history, noise)[: self.config.n_action_steps]
