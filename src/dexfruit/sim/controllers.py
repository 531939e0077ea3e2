"""Hand-written grasp controllers for the pick-and-place task (no learning).

`TactileGrasp` closes the jaw slowly until both DenseTact images show contact
(energy >= tau), then squeezes a small extra amount: the force that holds a fruit
of the width it just felt against slipping (safety factor 2), divided by the
fingertip's series stiffness. It adapts to every fruit size because the contact
decides where the squeeze starts and how much is needed. `FixedGrasp` is the same
motion with the jaw closed to one width, the kind's average fruit width less the
average squeeze: what a policy that overfits to the average size does (paper
Section V-D). It misses or drops small fruit and over-squeezes large ones.

Both read the observation (pose and tactile images) and, for where to reach,
the fruit's grasp point from `info` (the operator's eyes); neither sees forces.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import Enum, auto

import numpy as np

from dexfruit.rotations import matrix_to_rot6d, rot6d_to_matrix
from dexfruit.sim.catalogue import Catalogue, FruitSpec
from dexfruit.sim.env import GOAL_CENTER
from dexfruit.sim.scene import series_stiffness
from dexfruit.sim.world import TOP_DOWN
from dexfruit.tactile import TAU, tactile_energy

GRAVITY = 9.81


def obs_rotation(obs: dict) -> np.ndarray:
    """The tool's rotation matrix (world from tool: its columns are the tool axes)."""
    return rot6d_to_matrix(obs["pose"][3:9])


class Phase(Enum):
    APPROACH = auto()
    DESCEND = auto()
    CLOSE = auto()
    SQUEEZE = auto()
    LIFT = auto()
    CARRY = auto()
    PLACE = auto()
    RELEASE = auto()
    RETREAT = auto()
    DONE = auto()


@dataclass(frozen=True)
class GraspConfig:
    """Motion parameters shared by both controllers."""

    speed: float = 0.12
    """Wrist speed between waypoints (m/s)."""
    hover: float = 0.06
    """Height above the grasp point to approach from and to lift to (m)."""
    close_speed: float = 0.008
    """Jaw closing speed while feeling for contact (m/s of opening)."""
    safety_factor: float = 2.0
    """Hold force / the force that just balances the heaviest fruit of the kind."""
    settle_steps: int = 4
    """Control steps to let the squeeze settle before lifting."""
    release_steps: int = 6
    tau: float = TAU


@dataclass(frozen=True)
class Variability:
    """Per-episode spread of a human demonstrator, so a policy must condition on the fruit.

    The paper's teleoperated demos vary start pose (the env randomises it) and fruit
    (instance and size); a person also varies speed, aim and squeeze and never moves
    in perfectly straight lines.
    """

    speed: tuple[float, float] = (0.08, 0.16)
    """Range of the wrist speed (m/s), drawn per episode."""
    safety_factor: tuple[float, float] = (1.8, 2.4)
    """Range of the squeeze's safety factor, drawn per episode."""
    aim_error: float = 0.001
    """Std of the error aiming at the grasp point (m), per axis."""
    place_scatter: float = 0.015
    """Half-width of where on the goal square the fruit is set down (m)."""
    path_noise: float = 0.002
    """Std of a smooth (first-order, 0.5 s) wobble of the wrist target while moving (m)."""


def expected_mass(spec: FruitSpec, width: float) -> float:
    """Mass a fruit of this kind and width should have, from the catalogue's size classes.

    What an operator knows from experience: a bigger berry is a heavier berry.
    """
    aspect = 0.5 * (spec.aspect[0] + spec.aspect[1])
    points = sorted(
        (length * aspect, mass)
        for c in spec.sizes.values()
        for length, mass in zip(c.length, c.mass, strict=True)
    )
    widths, masses = zip(*points, strict=True)
    return float(np.interp(width, widths, masses))


def hold_squeeze(
    catalogue: Catalogue, spec: FruitSpec, safety_factor: float, width: float | None = None
) -> float:
    """Extra closure per finger (m) past contact that holds a fruit of this width.

    Without a width, the heaviest fruit of the kind is assumed.
    """
    if width is None:
        mass = max(s.mass[1] for s in spec.sizes.values())
    else:
        mass = expected_mass(spec, width)
    force = safety_factor * mass * GRAVITY / (2.0 * spec.friction)
    k = series_stiffness(spec.stiffness_n_per_mm, catalogue.sensor.gel_stiffness_n_per_mm)
    return force / (k * 1e3)


def average_width(spec: FruitSpec) -> float:
    """Mean fruit width over the kind's size classes (class midpoints)."""
    lengths = [0.5 * (s.length[0] + s.length[1]) for s in spec.sizes.values()]
    return float(np.mean(lengths)) * 0.5 * (spec.aspect[0] + spec.aspect[1])


class TactileGrasp:
    """Pick and place, closing the jaw until the DenseTact images show contact."""

    fixed_width: float | None = None

    def __init__(
        self,
        catalogue: Catalogue,
        spec: FruitSpec,
        config: GraspConfig | None = None,
        variability: Variability | None = None,
    ):
        self.base_config = config or GraspConfig()
        self.variability = variability
        self.catalogue, self.spec = catalogue, spec
        self.max_opening = catalogue.gripper.max_opening

    def reset(self, obs: dict, info: dict, rng: np.random.Generator | None = None) -> None:
        """Start an episode; with `variability`, `rng` draws this episode's manner."""
        self.config = self.base_config
        self.phase = Phase.APPROACH
        self.grasp_point = np.asarray(info["grasp_point"], dtype=np.float64).copy()
        self.goal = np.array(GOAL_CENTER, dtype=np.float64)
        self.path_std = 0.0
        self.wobble = np.zeros(3)
        v = self.variability
        if v is not None:
            if rng is None:
                raise ValueError("a controller with variability needs an rng in reset()")
            self.config = replace(
                self.config,
                speed=rng.uniform(*v.speed),
                safety_factor=rng.uniform(*v.safety_factor),
            )
            self.grasp_point += rng.normal(0.0, v.aim_error, 3)
            self.goal += rng.uniform(-v.place_scatter, v.place_scatter, 2)
            self.path_std = v.path_noise
            self.rng = rng
        self.target = obs["pose"][:3].copy()
        self.closure = 0.0
        self.counter = 0
        self.lift_z = self.grasp_point[2] + self.config.hover
        # Set the fruit down with its lowest point 3 mm above the table.
        self.place_z = self.grasp_point[2] - float(info["fruit_bottom"]) + 0.003
        self.rot6d = matrix_to_rot6d(TOP_DOWN)

    def _closure_for_width(self, width: float) -> float:
        return float(np.clip(1.0 - width / self.max_opening, 0.0, 1.0))

    def _move(self, goal: np.ndarray, dt: float) -> bool:
        delta = goal - self.target
        dist = float(np.linalg.norm(delta))
        step = self.config.speed * dt
        self.target = goal.copy() if dist <= step else self.target + delta * step / dist
        return dist <= step

    def _touching(self, obs: dict) -> tuple[bool, bool]:
        """Which DenseTact (left, right) shows contact: energy >= tau."""
        return tuple(
            tactile_energy(obs[f"tactile_{s}"], obs[f"tactile_{s}_ref"]) >= self.config.tau
            for s in ("left", "right")
        )

    def _close_phase(self, obs: dict, dt: float) -> None:
        """Feel for contact on both fingers, then squeeze just enough for the width felt.

        When only one finger touches, the wrist follows that finger outwards while the jaw
        keeps closing, as an operator re-centres on a fruit: the touching finger stays put
        instead of pushing the fruit against its cradle.
        """
        left, right = self._touching(obs)
        if left and right:
            width = (1.0 - obs["pose"][9]) * self.max_opening
            squeeze = hold_squeeze(self.catalogue, self.spec, self.config.safety_factor, width)
            self.hold_closure = self._closure_for_width(width - 2.0 * squeeze)
            self.phase, self.counter = Phase.SQUEEZE, 0
        elif self.closure >= 1.0:
            self.hold_closure = 1.0
            self.phase, self.counter = Phase.SQUEEZE, 0  # closed on nothing: a miss
        else:
            self._close_towards(1.0, dt)
            if left != right:
                tool_y = obs_rotation(obs)[:, 1]  # the left finger sits on the tool's +y side
                shift = 0.5 * self.config.close_speed * dt * (1.0 if left else -1.0)
                self.target = self.target + shift * tool_y

    def _close_towards(self, closure: float, dt: float) -> None:
        """Move the jaw command towards `closure` at the feeling speed (no slamming)."""
        step = self.config.close_speed * dt / self.max_opening
        self.closure = float(np.clip(closure, self.closure - step, self.closure + step))

    def act(self, obs: dict, dt: float = 0.1) -> np.ndarray:
        c, p = self.config, self.phase
        if p is Phase.APPROACH:
            if self._move(self.grasp_point + [0, 0, c.hover], dt):
                self.phase = Phase.DESCEND
        elif p is Phase.DESCEND:
            if self._move(self.grasp_point, dt):
                self.counter += 1
                if self.counter >= 2:
                    self.phase = Phase.CLOSE
                    # Close fast to a little outside the widest fruit the jaw may meet.
                    self.closure = self._closure_for_width(self.max_opening * 0.75)
        elif p is Phase.CLOSE:
            if self.fixed_width is not None:
                self.hold_closure = self._closure_for_width(self.fixed_width)
                self.phase, self.counter = Phase.SQUEEZE, 0
            else:
                self._close_phase(obs, dt)
        elif p is Phase.SQUEEZE:
            self._close_towards(self.hold_closure, dt)
            if self.closure == self.hold_closure:
                self.counter += 1
            if self.counter >= c.settle_steps:
                self.phase = Phase.LIFT
        elif p is Phase.LIFT:
            if self._move(np.array([*self.grasp_point[:2], self.lift_z]), dt):
                self.phase = Phase.CARRY
        elif p is Phase.CARRY:
            if self._move(np.array([*self.goal, self.lift_z]), dt):
                self.phase = Phase.PLACE
        elif p is Phase.PLACE:
            if self._move(np.array([*self.goal, self.place_z]), dt):
                self.phase, self.counter = Phase.RELEASE, 0
        elif p is Phase.RELEASE:
            self.closure = 0.0
            self.counter += 1
            if self.counter >= c.release_steps:
                self.phase = Phase.RETREAT
        elif p is Phase.RETREAT and self._move(np.array([*self.goal, self.lift_z]), dt):
            self.phase = Phase.DONE
        return np.concatenate([self.target + self._wobble(dt), self.rot6d, [self.closure]])

    def _wobble(self, dt: float) -> np.ndarray:
        """Smooth path noise while the wrist travels in free space; none near the cradle."""
        if self.path_std == 0.0:
            return np.zeros(3)
        if self.phase not in (Phase.APPROACH, Phase.CARRY, Phase.RETREAT):
            self.wobble = np.zeros(3)  # restart from zero: a jump would knock the fruit
            return self.wobble
        keep = np.exp(-dt / 0.5)
        self.wobble = keep * self.wobble + np.sqrt(1 - keep**2) * self.rng.normal(
            0.0, self.path_std, 3
        )
        return self.wobble


class FixedGrasp(TactileGrasp):
    """The same pick and place with the jaw closed to one average-fruit width."""

    def __init__(
        self,
        catalogue: Catalogue,
        spec: FruitSpec,
        config: GraspConfig | None = None,
        variability: Variability | None = None,
    ):
        super().__init__(catalogue, spec, config, variability)
        width = average_width(spec)
        self.fixed_width = width - 2.0 * hold_squeeze(
            catalogue, spec, self.base_config.safety_factor, width
        )


def expert(catalogue: Catalogue, spec: FruitSpec) -> TactileGrasp:
    """The demonstrator: the tactile grasp with a person's episode-to-episode spread."""
    return TactileGrasp(catalogue, spec, variability=Variability())


CONTROLLERS = {"scripted": TactileGrasp, "scripted-fixed": FixedGrasp, "expert": expert}
