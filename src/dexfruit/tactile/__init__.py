"""Tactile signal processing: the one definition of difference image and contact."""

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
    "REFERENCE_PIXELS",
    "TAU",
    "contact_energy",
    "difference_image",
    "in_contact",
    "read_sensor_image",
    "tactile_energy",
    "to_gray",
]
