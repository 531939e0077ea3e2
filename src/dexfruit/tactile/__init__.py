"""Tactile signal processing: the one definition of difference image and contact."""

from dexfruit.tactile.keys import (
    REFERENCE_KEYS,
    SENSORS,
    TACTILE_KEYS,
    reference_key,
    tactile_differences,
    tactile_energies,
)
from dexfruit.tactile.preprocessing import (
    GAIN,
    REFERENCE_PIXELS,
    TAU,
    contact_energy,
    difference_image,
    in_contact,
    read_sensor_image,
    tactile_energy,
    to_gray,
)

__all__ = [
    "GAIN",
    "REFERENCE_KEYS",
    "REFERENCE_PIXELS",
    "SENSORS",
    "TACTILE_KEYS",
    "TAU",
    "contact_energy",
    "difference_image",
    "in_contact",
    "read_sensor_image",
    "reference_key",
    "tactile_differences",
    "tactile_energies",
    "tactile_energy",
    "to_gray",
]
