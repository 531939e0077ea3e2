"""Hand-written grasp controllers for the pick-and-place task (no learning).

`TactileGrasp` closes the jaw slowly until both DenseTact images show contact
(energy >= tau), then closes the command further: the force that holds a fruit
of the width it just felt against slipping (safety factor 3), divided by the
series stiffness of fruit, gel dome and the compliant jaw servo. It adapts to every
fruit size because the contact decides where the squeeze starts and how much is
needed. `FixedGrasp` is the same motion with the jaw closed to one width, the kind's
average fruit width less the average squeeze: what a policy that overfits to the
average size does (paper Section V-D). It misses or drops small fruit and squeezes large
ones harder.

Both read the observation (pose and tactile images) and, for where to reach,
the fruit's grasp point from `info` (the operator's eyes); neither sees forces.

Every phase change and every jaw command follows from what the observation shows
(where the wrist and the jaw are, whether the sensors feel contact), never from a
timer: a policy cloned from these demos sees everything the expert decided on, so the
observation window determines the expert's next action.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from enum import Enum, auto

import numpy as np

from dexfruit.rotations import matrix_to_rot6d, rot6d_to_matrix
from dexfruit.sim.catalogue import Catalogue, FruitSpec
from dexfruit.sim.config import SPEED_SPREAD
from dexfruit.sim.scene import GOAL_CENTER, series_stiffness
from dexfruit.sim.world import TOP_DOWN
from dexfruit.tactile import TAU, tactile_energies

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
    """Jaw closing speed while feeling for contact (m/s of opening): each command leads
    the measured jaw by this speed times one control period."""
    safety_factor: float = 3.0
    """Hold force / the force that just balances a fruit of the width felt. 3 keeps the
    fruit through a 0.02 jaw-command jitter (bench/grip_jitter.py) and stays well below
    the ~1 N per finger that bruises a strawberry."""
    arrive_tolerance: float = 0.004
    """The measured wrist is at a waypoint when this close (m) and still: then the jaw starts."""
    still_tolerance: float = 0.001
    """The measured wrist is still when it moved less than this (m) in a step."""
    settle_tolerance: float = 0.002
    """The squeeze has settled when the measured closure moved less than this in a step."""
    open_closure: float = 0.05
    """Measured closure below which the released jaw counts as open (then retreat)."""
    touch_force: float = 0.15
    """Finger force (N) the feeling command presses with: about twice the force that
    first shows as contact (energy >= tau) on a medium fruit."""
    tau: float = TAU
    feel: float = 0.5 * TAU
    """Contact energy at which a finger starts to feel the fruit: from there the feeling
    command presses on from itself (a small fruit seen at a low resolution may need more
    than `touch_force` to reach tau), and collection's DART noise fades out."""


@dataclass(frozen=True)
class Variability:
    """Per-episode spread of a human demonstrator beyond what the env varies.

    The paper's teleoperated demos vary start pose (the env randomises it) and fruit
    (instance and size); a person also varies their speed. Two measured poses show the
    speed only roughly (the wrist follower's steps alternate in length): a regressor on
    privileged state predicts the executed actions to 5.6 mm with a 0.08-0.16 m/s spread
    and to 2.3 mm at one speed. Yet cloned from one-speed demos it picked 6 of 72 fruit in
    closed loop, from spread demos 45 of 72 (docs/policy.md): the spread keeps a policy
    from replaying one timing, so collection keeps it. Spreads a policy could never see
    (aim error, goal scatter, squeeze margin, path wobble) are gone.
    """

    speed: tuple[float, float]
    """Range of the wrist speed (m/s), drawn per episode."""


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
    k = series_stiffness(
        spec.stiffness_n_per_mm,
        catalogue.sensor.gel_stiffness_n_per_mm,
        catalogue.gripper.servo_stiffness_n_per_mm,
    )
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
        # The jaw closes fast to a little outside the widest fruit it may meet, then feels.
        self.fast_closure = self._closure_for_width(self.max_opening * 0.75)
        # Closure past the fingers that makes the compliant servo press with touch_force.
        servo = catalogue.gripper.servo_stiffness_n_per_mm * 1e3
        self.touch_press = 2.0 * self.base_config.touch_force / servo / self.max_opening

    def reset(self, obs: dict, info: dict, rng: np.random.Generator | None = None) -> None:
        """Start an episode; with `variability`, `rng` draws this episode's speed."""
        self.config = self.base_config
        self.phase = Phase.APPROACH
        self.grasp_point = np.asarray(info["grasp_point"], dtype=np.float64).copy()
        self.goal = np.array(GOAL_CENTER, dtype=np.float64)
        v = self.variability
        if v is not None:
            if rng is None:
                raise ValueError("a controller with variability needs an rng in reset()")
            self.config = replace(self.config, speed=rng.uniform(*v.speed))
        self.target = obs["pose"][:3].copy()
        self.closure = 0.0
        self.last_closure = float(obs["pose"][9])
        self.last_position = obs["pose"][:3].copy()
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
        return tuple(e >= self.config.tau for e in tactile_energies(obs))

    def _close_phase(self, obs: dict, dt: float) -> None:
        """Feel for contact on both fingers, then squeeze just enough for the width felt.

        The command leads the *measured* jaw by one period at the feeling speed plus the
        servo deflection that presses with `touch_force`, so a jaw that was held back (a
        pause, a slow actuator) is closed on from where it is; once a finger feels the
        fruit the command also keeps advancing from itself, so a compliant jaw stopped by
        the fruit presses until both sensors show contact.

        When only one finger touches, the wrist follows that finger outwards while the jaw
        keeps closing, as an operator re-centres on a fruit: the touching finger stays put
        instead of pushing the fruit against its cradle.
        """
        energies = tactile_energies(obs)
        left, right = (e >= self.config.tau for e in energies)
        measured = float(obs["pose"][9])
        if left and right:
            width = (1.0 - measured) * self.max_opening
            squeeze = hold_squeeze(self.catalogue, self.spec, self.config.safety_factor, width)
            self.hold_closure = self._closure_for_width(width - 2.0 * squeeze)
            self.phase = Phase.SQUEEZE
            self._close_towards(self.hold_closure, dt)
        elif measured >= 1.0 - 1e-3:
            self.hold_closure = 1.0
            self.phase = Phase.SQUEEZE  # closed on nothing: a miss
        else:
            lead = self.config.close_speed * dt / self.max_opening
            command = measured + lead + self.touch_press
            if max(energies) >= self.config.feel:
                command = max(command, self.closure + lead)
            self.closure = min(1.0, max(self.fast_closure, command))
            if left != right:
                tool_y = obs_rotation(obs)[:, 1]  # the left finger sits on the tool's +y side
                shift = 0.5 * self.config.close_speed * dt * (1.0 if left else -1.0)
                self.target = self.target + shift * tool_y

    def _close_towards(self, closure: float, dt: float) -> None:
        """Move the jaw command towards `closure` at the feeling speed (no slamming)."""
        step = self.config.close_speed * dt / self.max_opening
        self.closure = float(np.clip(closure, self.closure - step, self.closure + step))

    def _at(self, obs: dict, point: np.ndarray, moved: float) -> bool:
        """Whether the measured wrist has come to rest at `point` (what the window shows)."""
        near = np.linalg.norm(obs["pose"][:3] - point) <= self.config.arrive_tolerance
        return bool(near and moved < self.config.still_tolerance)

    def act(self, obs: dict, dt: float = 0.1) -> np.ndarray:
        c, p = self.config, self.phase
        measured = float(obs["pose"][9])
        settled = abs(measured - self.last_closure) < c.settle_tolerance
        moved = float(np.linalg.norm(obs["pose"][:3] - self.last_position))
        self.last_closure, self.last_position = measured, obs["pose"][:3].copy()
        if p is Phase.APPROACH:
            if self._move(self.grasp_point + [0, 0, c.hover], dt):
                self.phase = Phase.DESCEND
        elif p is Phase.DESCEND:
            if self._move(self.grasp_point, dt) and self._at(obs, self.grasp_point, moved):
                self.phase = Phase.CLOSE
                self.closure = self.fast_closure
        elif p is Phase.CLOSE:
            if self.fixed_width is not None:
                self.hold_closure = self._closure_for_width(self.fixed_width)
                self.phase = Phase.SQUEEZE
            else:
                self._close_phase(obs, dt)
        elif p is Phase.SQUEEZE:
            self._close_towards(self.hold_closure, dt)
            if self.closure == self.hold_closure and settled:
                self.phase = Phase.LIFT
        elif p is Phase.LIFT:
            if self._move(np.array([*self.grasp_point[:2], self.lift_z]), dt):
                self.phase = Phase.CARRY
        elif p is Phase.CARRY:
            if self._move(np.array([*self.goal, self.lift_z]), dt):
                self.phase = Phase.PLACE
        elif p is Phase.PLACE:
            if self._move(np.array([*self.goal, self.place_z]), dt):
                self.phase = Phase.RELEASE
        elif p is Phase.RELEASE:
            self.closure = 0.0
            if measured < c.open_closure:
                self.phase = Phase.RETREAT
        elif p is Phase.RETREAT and self._move(np.array([*self.goal, self.lift_z]), dt):
            self.phase = Phase.DONE
        return np.concatenate([self.target, self.rot6d, [self.closure]])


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


def expert(
    catalogue: Catalogue, spec: FruitSpec, speed_spread: float = SPEED_SPREAD
) -> TactileGrasp:
    """The demonstrator: the tactile grasp, its speed drawn per episode within
    ``speed_spread`` (m/s) of the default (0: always the default; `Variability`)."""
    speed = GraspConfig().speed
    if not 0.0 <= speed_spread < speed:
        raise ValueError(f"speed_spread must be in [0, {speed}) m/s, got {speed_spread}")
    spread = Variability(speed=(speed - speed_spread, speed + speed_spread))
    return TactileGrasp(catalogue, spec, variability=spread if speed_spread > 0 else None)


CONTROLLERS = {"scripted": TactileGrasp, "scripted-fixed": FixedGrasp, "expert": expert}
