"""Teleoperators: a person's commands turned into the robot's next 10-D absolute target.

Each tick the target is the *measured* pose plus this tick's velocity command (a step in
the base frame and a turn about its vertical axis), so letting go holds the arm where it
is and a target can never run away from a slow arm. The jaw is commanded apart from the
pose (0 open .. 1 closed): its measured closure stops at the fruit, the command does not.

`KeyboardTeleop` reads a terminal (or, without one, a pipe: one line per tick) and also
gives the recorder its episode keys; `SpaceMouseTeleop` reads a 3Dconnexion SpaceMouse
(pyspacemouse, the `hardware` extra) with episode keys from a keyboard; `ScriptedTeleop`
wraps a function, so a recording runs without a person.
"""

from __future__ import annotations

import contextlib
import os
import queue
import re
import select
import sys
import termios
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from typing import Any, TextIO

import numpy as np

from dexfruit.robot.interface import Observation
from dexfruit.rotations import matrix_to_rot6d, rot6d_to_matrix

HARDWARE_HINT = "pip install 'dexfruit[hardware]'"


class Event(Enum):
    """Episode keys the recorder acts on."""

    START_STOP = "start/stop"
    """Enter: start an episode, or stop it and keep it."""
    DISCARD = "discard"
    """Backspace or x: stop the episode and throw it away."""
    QUIT = "quit"
    """Esc or Q (or the end of piped input): end the session; an episode in progress is
    thrown away."""


EVENT_KEYS = {
    "\n": Event.START_STOP,
    "\r": Event.START_STOP,
    "\x7f": Event.DISCARD,
    "\x08": Event.DISCARD,
    "x": Event.DISCARD,
    "\x1b": Event.QUIT,
    "Q": Event.QUIT,
}
MOTION_KEYS = {
    "w": (0, 1),
    "s": (0, -1),
    "a": (1, 1),
    "d": (1, -1),
    "r": (2, 1),
    "f": (2, -1),
    "q": (3, 1),
    "e": (3, -1),
    " ": (4, 1),
    "c": (4, 1),
    "o": (4, -1),
}
"""Key -> (command axis, sign): x, y, z in the robot's base frame, yaw about its z, jaw
(+ closes)."""
ESCAPE_SEQUENCE = re.compile(r"\x1b(\[[0-9;]*[A-Za-z~]|O[A-Za-z])")
"""What a terminal sends for arrow, function and other special keys."""
KEY_HELP = (
    "w/s: +x/-x, a/d: +y/-y, r/f: up/down, q/e: turn left/right, space or c: close the jaw, "
    "o: open it; Enter: start/stop (keep) an episode, Backspace or x: discard it, Esc or Q: "
    "quit"
)


def step_target(pose: np.ndarray, step: np.ndarray, turn: float, jaw: float) -> np.ndarray:
    """The 10-D target ``step`` (m, base frame) from the measured ``pose``, turned by
    ``turn`` rad about the base's vertical axis, with jaw command ``jaw``."""
    c, s = np.cos(turn), np.sin(turn)
    yaw = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    rotation = yaw @ rot6d_to_matrix(pose[3:9])
    position = np.asarray(pose[:3], dtype=np.float64) + step
    return np.concatenate([position, matrix_to_rot6d(rotation), [np.clip(jaw, 0.0, 1.0)]])


class KeyInput:
    """Keys from a stream: a terminal in cbreak mode (read in a thread; `read` returns what
    arrived since the last call and never blocks), or anything else line by line (`read`
    returns the next line and waits for it: a pipe drives the loop one tick per line; an
    empty line is Enter, the end of the input is Esc)."""

    def __init__(self, stream: TextIO | None = None) -> None:
        self.stream = stream or sys.stdin
        self.is_tty = self.stream.isatty()
        self._keys: queue.Queue[str] = queue.Queue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._saved: Any = None

    def connect(self) -> None:
        """In a terminal: cbreak mode (keys without Enter, Ctrl-C still works) and the
        reader thread; `disconnect` restores the terminal."""
        if not self.is_tty or self._thread is not None:
            return
        fd = self.stream.fileno()
        self._saved = termios.tcgetattr(fd)
        tty.setcbreak(fd)
        self._stop.clear()
        self._thread = threading.Thread(target=self._pump, args=(fd,), daemon=True)
        self._thread.start()

    def _pump(self, fd: int) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([fd], [], [], 0.05)
            if ready:
                # An arrow or function key's escape sequence is not Esc: dropped.
                chunk = ESCAPE_SEQUENCE.sub("", os.read(fd, 64).decode(errors="ignore"))
                if chunk:
                    self._keys.put(chunk)

    def read(self) -> str:
        """This tick's keys."""
        if not self.is_tty:
            line = self.stream.readline()
            return (line.rstrip("\n") or "\n") if line else "\x1b"
        chunks = []
        with contextlib.suppress(queue.Empty):
            while True:
                chunks.append(self._keys.get_nowait())
        return "".join(chunks)

    def wait(self, timeout: float | None = None) -> str:
        """The next keys, waiting for them (up to ``timeout`` s in a terminal)."""
        if not self.is_tty:
            return self.read()
        with contextlib.suppress(queue.Empty):
            return self._keys.get(timeout=timeout)
        return ""

    def disconnect(self) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
            termios.tcsetattr(self.stream.fileno(), termios.TCSADRAIN, self._saved)


class _EpisodeKeys:
    """Episode events from a `KeyInput`, collected as the keys are read."""

    keys: KeyInput
    _events: list[Event]

    def _events_in(self, chars: str) -> None:
        self._events.extend(EVENT_KEYS[ch] for ch in chars if ch in EVENT_KEYS)

    def take_events(self) -> list[Event]:
        """The episode keys read since the last call (by `get_action` or `wait_event`)."""
        events, self._events = self._events, []
        return events

    def wait_event(self) -> Event:
        """Between episodes: wait for an episode key (motion keys are ignored)."""
        while not self._events:
            self._events_in(self.keys.wait(timeout=0.1))
        return self._events.pop(0)


@dataclass(frozen=True)
class KeyboardConfig:
    """Step sizes of keyboard teleoperation: each key press is one step, so holding a key
    (the terminal repeats it about 30 times a second) moves at about 30 steps per second."""

    step: float = 0.004
    """Tool motion per key press (m)."""
    max_step: float = 0.015
    """Most the tool moves in one tick (m), however many presses arrived (0.15 m/s at
    10 Hz, under the safety layer's 0.5 m/s)."""
    turn: float = 0.03
    """Turn per q/e press (rad)."""
    jaw_step: float = 0.02
    """Jaw closure per press (1 = closed): about 50 presses from open to closed, fine
    enough to stop at the first touch."""


class KeyboardTeleop(_EpisodeKeys):
    """Teleoperation from the keyboard (`KEY_HELP`)."""

    def __init__(self, config: KeyboardConfig | None = None, stream: TextIO | None = None):
        self.config = config or KeyboardConfig()
        self.keys = KeyInput(stream)
        self._events: list[Event] = []
        self._jaw: float | None = None

    def connect(self) -> None:
        self.keys.connect()

    def disconnect(self) -> None:
        self.keys.disconnect()

    def start_episode(self, observation: Observation) -> None:
        """The jaw command starts where the jaw is."""
        self._jaw = float(observation.pose[9])

    def get_action(self, observation: Observation) -> np.ndarray:
        chars = self.keys.read()
        self._events_in(chars)
        command = np.zeros(5)
        for ch in chars:
            if ch in MOTION_KEYS:
                axis, sign = MOTION_KEYS[ch]
                command[axis] += sign
        c = self.config
        step = command[:3] * c.step
        length = float(np.linalg.norm(step))
        if length > c.max_step:
            step *= c.max_step / length
        if self._jaw is None:
            self._jaw = float(observation.pose[9])
        self._jaw = float(np.clip(self._jaw + command[4] * c.jaw_step, 0.0, 1.0))
        return step_target(observation.pose, step, command[3] * c.turn, self._jaw)


@dataclass(frozen=True)
class SpaceMouseConfig:
    """How SpaceMouse deflection becomes motion: full deflection is the top speed."""

    max_speed: float = 0.1
    """Tool speed at full deflection (m/s)."""
    max_turn_rate: float = 0.5
    """Turn rate about the vertical at full twist (rad/s)."""
    deadband: float = 0.1
    """Deflection (share of full) ignored, so a hand resting on the cap does not drift;
    above it the speed rises from zero."""
    axis_signs: tuple[float, ...] = (1.0, 1.0, 1.0)
    """Sign of each of x, y, z: the device's x right, y away from you, z up (pyspacemouse's
    HID_Z_UP convention) meet the robot's base axes as you stand; flip those that do not."""
    jaw_speed: float = 0.5
    """Jaw closure per second while a button is held (left closes, right opens)."""


def _deadband(value: float, band: float) -> float:
    magnitude = max(0.0, abs(value) - band) / (1.0 - band)
    return float(np.sign(value) * min(magnitude, 1.0))


class SpaceMouseTeleop(_EpisodeKeys):
    """Teleoperation from a SpaceMouse: translation and twist set the tool's velocity (roll
    and pitch are ignored: the grasp stays top-down), the two buttons close and open the
    jaw. Episode keys come from ``keys`` (a `KeyInput`, by default the terminal).

    A reader thread keeps the device's newest state (`update`); HID needs the system hidapi
    library (``libhidapi-hidraw0``) and read access to the device (docs/hardware.md).
    """

    def __init__(
        self,
        config: SpaceMouseConfig | None = None,
        control_hz: float = 10.0,
        keys: KeyInput | None = None,
    ) -> None:
        self.config, self.control_hz = config or SpaceMouseConfig(), control_hz
        self.keys = keys if keys is not None else KeyInput()
        self._events: list[Event] = []
        self._state: Any = None
        self._jaw: float | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._device: Any = None

    def connect(self) -> None:
        try:
            import pyspacemouse
        except ImportError as error:
            raise ImportError(
                f"the SpaceMouse needs pyspacemouse, which is not installed: {HARDWARE_HINT} "
                "(and the system hidapi: apt install libhidapi-hidraw0)"
            ) from error
        try:
            self._device = pyspacemouse.open(
                axis_convention=pyspacemouse.AxisConvention.HID_Z_UP, nonblocking=True
            )
        except RuntimeError as error:
            raise RuntimeError(
                f"no SpaceMouse could be opened ({error}); is it plugged in, is "
                "libhidapi-hidraw0 installed, and may you read /dev/hidraw* (docs/hardware.md "
                "has the udev rule)?"
            ) from error
        self.keys.connect()
        self._stop.clear()
        self._thread = threading.Thread(target=self._pump, daemon=True)
        self._thread.start()

    def _pump(self) -> None:
        while not self._stop.is_set():
            self.update(self._device.read())
            time.sleep(0.001)  # the device reports at about 100 Hz; reads do not block

    def update(self, state: Any) -> None:
        """The device's newest state (pyspacemouse's `SpaceMouseState`: x, y, z, roll,
        pitch, yaw in -1..1 and a list of buttons)."""
        with self._lock:
            self._state = state

    def disconnect(self) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
            self._device.close()
            self.keys.disconnect()

    def start_episode(self, observation: Observation) -> None:
        self._jaw = float(observation.pose[9])

    def get_action(self, observation: Observation) -> np.ndarray:
        self._events_in(self.keys.read())
        with self._lock:
            state = self._state
        c, dt = self.config, 1.0 / self.control_hz
        if self._jaw is None:
            self._jaw = float(observation.pose[9])
        if state is None:  # nothing read yet: hold
            return step_target(observation.pose, np.zeros(3), 0.0, self._jaw)
        axes = np.array([_deadband(getattr(state, a), c.deadband) for a in ("x", "y", "z")])
        step = np.asarray(c.axis_signs) * axes * c.max_speed * dt
        turn = _deadband(state.yaw, c.deadband) * c.max_turn_rate * dt
        buttons = list(state.buttons) + [0, 0]
        self._jaw = float(np.clip(self._jaw + (buttons[0] - buttons[1]) * c.jaw_speed * dt, 0, 1))
        return step_target(observation.pose, step, turn, self._jaw)


class ScriptedTeleop:
    """A function as the operator (``act(observation) -> target or None``), with an
    optional ``start(observation)`` at each episode's start: a recording without a person,
    e.g. the simulated expert. It has no episode keys, so the recorder starts each episode
    at once and ends it when the robot says it is done or at its tick limit."""

    def __init__(
        self,
        act: Callable[[Observation], np.ndarray | None],
        start: Callable[[Observation], None] | None = None,
    ) -> None:
        self.act, self.start = act, start

    def start_episode(self, observation: Observation) -> None:
        if self.start is not None:
            self.start(observation)

    def get_action(self, observation: Observation) -> np.ndarray | None:
        return self.act(observation)
