"""The one observation preprocessing path, shared by the training dataset and `predict`.

The paper's code fed BGR at inference, resized tactile images differently at training and
inference time and applied the vision switch in two separate places. Here raw uint8
frames become model tensors in exactly one function, `preprocess_frames`.

Tactile images are the grey-level difference images of `dexfruit.tactile` (gain, clip),
kept as ONE channel: replicating a grey image to three channels, as the paper does, is
the same as one channel into a first convolution whose weights are the sum of the three,
so the single channel changes nothing the network can express and costs a third.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch

from dexfruit.images import resize_square
from dexfruit.policy.config import PolicyConfig
from dexfruit.privileged import FRUIT_STATE_KEY
from dexfruit.tactile import (
    REFERENCE_KEYS,
    TACTILE_KEYS,
    contact_energy,
    difference_image,
    reference_key,
)

OBS_KEYS = ("wrist_rgb", *TACTILE_KEYS, *REFERENCE_KEYS, "pose")


def _to_unit_range(images: np.ndarray) -> torch.Tensor:
    """uint8 (..., H, W, C) -> float32 (..., C, H, W) in [-1, 1], RGB order kept."""
    tensor = torch.from_numpy(np.ascontiguousarray(images)).movedim(-1, -3)
    return (tensor.float() / 127.5 - 1.0).contiguous()


def tool_relative_state(fruit_state: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """(T, 4) grasp point xyz and fruit bottom -> the same less the tool's xyz (and z)."""
    return (np.asarray(fruit_state) - np.asarray(pose)[:, [0, 1, 2, 2]]).astype(np.float32)


def needed_keys(config: PolicyConfig) -> tuple[str, ...]:
    """Raw observation keys the policy reads (the tactile frames also feed the gate and
    the `state` variant's contact energies)."""
    keys: list[str] = ["pose"]
    if config.uses_state:
        keys.append(FRUIT_STATE_KEY)
    if config.uses_wrist:
        keys.append("wrist_rgb")
    if config.uses_tactile or config.gated or config.uses_state:
        keys += [*TACTILE_KEYS, *REFERENCE_KEYS]
    return tuple(keys)


def preprocess_frames(frames: Mapping[str, np.ndarray], config: PolicyConfig) -> dict[str, Any]:
    """Raw frames of one observation window -> model tensors (no batch dimension).

    frames: ``wrist_rgb`` (T, H, W, 3) uint8 RGB; ``tactile_left``/``tactile_right``
    (T, H', W', 3) uint8 and their references ``tactile_*_ref`` (H', W', 3); ``pose``
    (T, 10) in real units. Only `needed_keys` must be present.

    Returns ``pose`` (T, 10) float32 (real units; the model normalises it), ``energy``
    (T, 2) float32 contact energy per step and sensor (dexfruit.tactile, computed at the
    frames' own resolution, as the episode store records it), ``contact`` (T,) bool
    (energy >= tau on either sensor), ``wrist`` (T, 3, S, S) float32 in [-1, 1], blanked
    to -1 at contact steps when the image gate is on, and ``tactile`` (T, 2, 1, S, S)
    float32 in [-1, 1]; for the `state` variant ``state`` (T, 4) float32 (the privileged
    fruit state relative to the tool position, real units) and no tactile images.
    """
    size = config.image_size
    pose = np.asarray(frames["pose"], dtype=np.float32)
    steps = len(pose)
    out: dict[str, Any] = {"pose": torch.from_numpy(pose.copy())}
    energy = np.zeros((steps, len(TACTILE_KEYS)), dtype=np.float32)
    if config.uses_state:
        # Where the fruit is as seen from the tool (grasp point and bottom minus the tool's
        # position), as a wrist camera shows it: a small network then need not learn to
        # subtract two workspace-wide coordinates to millimetres.
        state = tool_relative_state(np.asarray(frames[FRUIT_STATE_KEY]), pose)
        out["state"] = torch.from_numpy(state)
    if TACTILE_KEYS[0] in needed_keys(config):
        diffs = []
        for j, key in enumerate(TACTILE_KEYS):
            frame = np.asarray(frames[key])
            ref = np.broadcast_to(np.asarray(frames[reference_key(key)]), frame.shape)
            diff = difference_image(frame, ref, config.tactile_gain)  # (T, H', W') uint8
            energy[:, j] = contact_energy(diff)
            if config.uses_tactile:
                # resize_square works on RGB; the grey image is resized as three equal channels.
                grey = resize_square(np.repeat(diff[..., None], 3, axis=-1), size)[..., :1]
                diffs.append(grey)
        if diffs:
            out["tactile"] = _to_unit_range(np.stack(diffs, axis=1))  # (T, 2, 1, S, S)
    contact = (energy >= config.tau).any(axis=1)
    out["energy"] = torch.from_numpy(energy)
    out["contact"] = torch.from_numpy(contact)
    if config.uses_wrist:
        wrist = resize_square(np.asarray(frames["wrist_rgb"]), size)
        if config.gated == "image" and contact.any():
            wrist = wrist.copy()
            wrist[contact] = 0  # the paper's switch: black image BEFORE normalisation
        out["wrist"] = _to_unit_range(wrist)
    return out


def stack_observations(
    obs_history: Sequence[Mapping[str, np.ndarray]], config: PolicyConfig
) -> dict[str, np.ndarray]:
    """The last ``n_obs_steps`` env observation dicts -> one frames window.

    Per-step keys are stacked in time; each step's reference frames must agree (one
    reference per episode, as in the store), and the latest one is used.
    """
    history = list(obs_history)[-config.n_obs_steps :]
    if len(history) < config.n_obs_steps:
        # Start of an episode: repeat the first observation, as the sampler pads windows.
        history = [history[0]] * (config.n_obs_steps - len(history)) + history
    keys = needed_keys(config)
    missing = [k for k in keys if k not in history[-1]]
    if missing:
        raise KeyError(f"observation lacks keys {missing} (policy needs {list(keys)})")
    frames: dict[str, np.ndarray] = {}
    for key in keys:
        if key in REFERENCE_KEYS:
            frames[key] = np.asarray(history[-1][key])
        else:
            frames[key] = np.stack([np.asarray(obs[key]) for obs in history])
    return frames


def collate(items: Sequence[Mapping[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Stack per-window tensors into a batch (the DataLoader's collate_fn)."""
    return {k: torch.stack([item[k] for item in items]) for k in items[0]}
