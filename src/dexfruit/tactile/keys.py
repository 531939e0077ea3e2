"""The one home of the tactile observation names: every store, env, policy and viewer key
for a DenseTact frame and its reference frame comes from here."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from dexfruit.tactile.preprocessing import difference_image, tactile_energy

SENSORS = ("left", "right")
"""The two fingers' sensors, left (tool +y) first."""

TACTILE_KEYS = tuple(f"tactile_{side}" for side in SENSORS)
"""Observation / store keys of the live DenseTact frames."""


def reference_key(key: str) -> str:
    """Key of the undeformed frame a tactile frame is compared with (the episode's first)."""
    return f"{key}_ref"


REFERENCE_KEYS = tuple(reference_key(key) for key in TACTILE_KEYS)


def tactile_differences(frames: Mapping[str, np.ndarray]) -> tuple[np.ndarray, ...]:
    """Difference image of each sensor (left, right); a reference broadcasts over a stack of
    frames, so one episode's frames take its single reference."""
    differences = []
    for key in TACTILE_KEYS:
        frame = frames[key]
        reference = np.broadcast_to(frames[reference_key(key)], frame.shape)
        differences.append(difference_image(frame, reference))
    return tuple(differences)


def tactile_energies(frames: Mapping[str, np.ndarray]) -> tuple[float, ...]:
    """Contact energy of each sensor (left, right) from frames holding both keys per sensor."""
    return tuple(tactile_energy(frames[key], frames[reference_key(key)]) for key in TACTILE_KEYS)
