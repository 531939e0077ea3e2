"""The fruit catalogue: typed views of `assets/fruits.toml`.

The numbers live in the TOML file (with their sources); this module only reads
and checks them, so a user can swap in measurements of their own fruit.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path

import numpy as np

FRUIT_KINDS = ("strawberry", "tomato", "blackberry")
"""The kinds of the bundled catalogue: the paper's three fruits. A catalogue file may
describe others; the world takes any kind its catalogue has."""


@dataclass(frozen=True)
class SizeClass:
    """Range of measured length (m) and mass (kg) of one size class."""

    length: tuple[float, float]
    mass: tuple[float, float]


@dataclass(frozen=True)
class FruitSpec:
    """Material, damage and appearance parameters of one fruit kind."""

    kind: str
    shape: str
    aspect: tuple[float, float]
    sizes: dict[str, SizeClass]
    friction: float
    stiffness_n_per_mm: float
    contact_modulus_kpa: float
    plastic_pressure_kpa: float
    bruise_pressure_kpa: float
    softening_rate: float
    damage_rate: float
    impact_speed_threshold: float
    impact_damage: float
    stiffness_loss: float
    damage_spread: float
    base_rgb: tuple[float, float, float]
    seed_rgb: tuple[float, float, float]
    calyx_rgb: tuple[float, float, float]
    bruise_rgb: tuple[float, float, float]
    bruise_visibility: float
    specular: float
    shininess: float

    def size_class(self, size: str) -> SizeClass:
        if size not in self.sizes:
            raise ValueError(
                f"{self.kind} has no size {size!r}; choose one of {sorted(self.sizes)}"
            )
        return self.sizes[size]


@dataclass(frozen=True)
class SensorSpec:
    dome_radius: float
    gel_stiffness_n_per_mm: float


@dataclass(frozen=True)
class GripperSpec:
    max_opening: float
    servo_stiffness_n_per_mm: float
    max_force_n: float
    max_speed: float


@dataclass(frozen=True)
class Catalogue:
    fruits: dict[str, FruitSpec]
    sensor: SensorSpec
    gripper: GripperSpec

    def fruit(self, kind: str) -> FruitSpec:
        if kind not in self.fruits:
            raise ValueError(f"unknown fruit {kind!r}; choose one of {sorted(self.fruits)}")
        return self.fruits[kind]


def _as_tuple(value):
    return tuple(value) if isinstance(value, list) else value


def _build(cls, table: dict, where: str, **extra):
    names = {f.name for f in fields(cls)} - set(extra)
    missing = names - set(table)
    unknown = set(table) - names
    if missing or unknown:
        raise ValueError(
            f"catalogue section {where}: missing {sorted(missing)}, unknown {sorted(unknown)}"
        )
    return cls(**{k: _as_tuple(v) for k, v in table.items()}, **extra)


def load_catalogue(path: str | Path | None = None) -> Catalogue:
    """Read and validate a catalogue file (default: the bundled `fruits.toml`)."""
    if path is None:
        text = resources.files("dexfruit.sim").joinpath("assets/fruits.toml").read_text()
    else:
        text = Path(path).read_text()
    raw = tomllib.loads(text)
    fruits = {}
    for kind, table in raw["fruit"].items():
        table = dict(table)
        sizes = {
            name: SizeClass(length=tuple(s["length"]), mass=tuple(s["mass"]))
            for name, s in table.pop("sizes").items()
        }
        spec = _build(FruitSpec, table, f"fruit.{kind}", kind=kind, sizes=sizes)
        if spec.plastic_pressure_kpa >= spec.bruise_pressure_kpa:
            raise ValueError(f"{kind}: plastic_pressure_kpa must be below bruise_pressure_kpa")
        fruits[kind] = spec
    return Catalogue(
        fruits=fruits,
        sensor=_build(SensorSpec, raw["sensor"], "sensor"),
        gripper=_build(GripperSpec, raw["gripper"], "gripper"),
    )


@dataclass(frozen=True)
class FruitInstance:
    """One concrete fruit drawn from a size class: what the scene is built from."""

    kind: str
    size: str
    length: float
    width: float
    mass: float
    shape_seed: int


def sample_instance(spec: FruitSpec, size: str, rng: np.random.Generator) -> FruitInstance:
    """Draw a fruit inside its size class; mass follows length within the class."""
    cls = spec.size_class(size)
    u = rng.uniform()
    length = cls.length[0] + u * (cls.length[1] - cls.length[0])
    mass = cls.mass[0] + u * (cls.mass[1] - cls.mass[0])
    width = length * rng.uniform(*spec.aspect)
    return FruitInstance(
        kind=spec.kind,
        size=size,
        length=float(length),
        width=float(width),
        mass=float(mass),
        shape_seed=int(rng.integers(2**31)),
    )
