"""Episodes as rerun recordings (.rrd), from a store or live from a rollout: the same
streams either way, so a recorded demo and a policy's trial look alike in the viewer."""

from __future__ import annotations

from pathlib import Path
from types import TracebackType

import numpy as np
import rerun as rr

from dexfruit.tactile import (
    SENSORS,
    TACTILE_KEYS,
    TAU,
    contact_energy,
    difference_image,
    reference_key,
)

RERUN_ENTITIES = (
    "camera/wrist",
    *(f"tactile/{side}/{part}" for side in SENSORS for part in ("frame", "difference")),
    *(f"contact_energy/{side}" for side in SENSORS),
    "contact_energy/tau",
    "pose/position",
    "action/position",
    "gripper/measured",
    "gripper/command",
)
"""What `RerunLog.step` logs at every step, on the ``step``, ``episode`` and ``time``
timelines (each sensor's reference frame is logged once per episode, as
``tactile/<side>/reference``)."""


class RerunLog:
    """A rerun recording written to ``out`` (.rrd) under a temporary name, renamed when
    closed. ``step(obs, action)`` logs one control step: an observation dict with the wrist
    and tactile frames, their ``*_ref`` references and the 10-D pose, and the 10-D action."""

    def __init__(self, out: str | Path, recording_id: str, control_hz: float) -> None:
        self.out = Path(out)
        if self.out.suffix != ".rrd":
            raise ValueError(f"a rerun recording is written to a .rrd file, not {self.out.name!r}")
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.out.with_name(f".{self.out.name}.writing")
        self.rec = rr.RecordingStream("dexfruit", recording_id=recording_id)
        self.rec.save(self.tmp)
        self.hz, self.steps, self.episode, self.episode_start = control_hz, 0, -1, 0
        self.references: dict[str, np.ndarray] = {}

    def new_episode(self) -> None:
        """Start the next episode: the ``episode`` timeline advances, time restarts at 0."""
        self.episode, self.episode_start = self.episode + 1, self.steps
        self.references = {}

    def step(self, obs: dict[str, np.ndarray], action: np.ndarray) -> None:
        if self.episode < 0:
            self.new_episode()
        rec = self.rec
        rec.set_time("step", sequence=self.steps)
        rec.set_time("episode", sequence=self.episode)
        rec.set_time("time", duration=(self.steps - self.episode_start) / self.hz)
        rec.log("camera/wrist", rr.Image(obs["wrist_rgb"]))
        for key, side in zip(TACTILE_KEYS, SENSORS, strict=True):
            reference = obs[reference_key(key)]
            if key not in self.references:
                rec.log(f"tactile/{side}/reference", rr.Image(reference))
                self.references[key] = reference
            diff = difference_image(obs[key], reference)
            rec.log(f"tactile/{side}/frame", rr.Image(obs[key]))
            rec.log(f"tactile/{side}/difference", rr.Image(diff, color_model="L"))
            rec.log(f"contact_energy/{side}", rr.Scalars(float(contact_energy(diff))))
        rec.log("contact_energy/tau", rr.Scalars(TAU))
        rec.log("pose/position", rr.Scalars(obs["pose"][:3]))
        rec.log("action/position", rr.Scalars(np.asarray(action)[:3]))
        rec.log("gripper/measured", rr.Scalars(float(obs["pose"][9])))
        rec.log("gripper/command", rr.Scalars(float(action[9])))
        self.steps += 1

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
        self.tmp.replace(self.out)

    def __enter__(self) -> RerunLog:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if kind is None:
            self.close()
        else:  # a failed run leaves no recording that looks complete
            self.rec.disconnect()
            self.tmp.unlink(missing_ok=True)
