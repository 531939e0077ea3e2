"""Record teleoperated demonstrations on any `Robot` into an episode store.

The loop `dexfruit collect` runs for the simulated expert, with a person in its place and
the robot behind `dexfruit.robot`: each tick at the robot's control rate (10 Hz, on the
wall clock, sleeping to each deadline as `deploy` does) reads an observation, asks the
teleoperator for a target, sends it through the safety layer and stores the observation
with the target actually sent. Each episode starts with `robot.start_episode`, which takes
the tactile references.

The store is the one `collect` writes (same keys, dtypes, image sizes and attributes, with
``source = "teleop"``), written through its crash-safe `append_episode`: an episode is
appended whole when it is stopped, so a killed recording keeps every finished episode,
and running the command again appends to the same store.

Keys (a `KeyboardTeleop`, or the keyboard beside a SpaceMouse): Enter starts an episode and
stops it (kept), Backspace or x discards it, Esc or Q ends the session (an episode in
progress is discarded). A teleoperator without keys (`ScriptedTeleop`) starts each
episode at once; an episode also ends when the robot says it is done (the simulator:
placed or dropped) or after ``max_ticks``.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dexfruit.data.store import EpisodeStore, StoreConfig
from dexfruit.images import resize_square
from dexfruit.robot.interface import Observation, Robot, Teleoperator
from dexfruit.robot.safety import SafetyLayer
from dexfruit.robot.teleop import KEY_HELP, Event
from dexfruit.runtime.config import RecordConfig
from dexfruit.tactile import TACTILE_KEYS

ENDS = {Event.START_STOP: "stopped", Event.DISCARD: "discarded", Event.QUIT: "quit"}
"""How an episode key ends an episode."""


def _say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _store_config(robot: Robot, teleop: Teleoperator, config: RecordConfig) -> StoreConfig:
    fruit, size = getattr(robot, "fruit", None), getattr(robot, "size", None)
    attrs: dict[str, Any] = {
        "record": asdict(config),
        "robot": type(robot).__name__,
        "teleop": type(teleop).__name__,
    }
    world = getattr(robot, "world_config", None)  # the simulated robot's world
    if is_dataclass(world):
        attrs["world"] = asdict(world)
    return StoreConfig(
        image_size=config.image_size,
        tactile_size=config.tactile_size,
        control_hz=robot.control_hz,
        source="teleop",
        fruit=fruit,
        sizes=(size,) if size else (),
        attrs=attrs,
    )


def _open_store(out: Path, wanted: StoreConfig) -> EpisodeStore:
    """``out`` opened to append (it must take these episodes) or created."""
    if not out.exists():
        return EpisodeStore.create(out, wanted)
    store = EpisodeStore.open(out, mode="a")
    attrs = store.attrs
    if store.schema != wanted.schema() or attrs["control_hz"] != wanted.control_hz:
        store.close()
        raise ValueError(
            f"{out} holds episodes with keys {sorted(store.schema)} at {attrs['control_hz']} Hz "
            f"and {store.schema['wrist_rgb'].shape[0]} px; these would have keys "
            f"{sorted(wanted.schema())} at {wanted.control_hz} Hz and {wanted.image_size} px: "
            "choose another --out"
        )
    if attrs["fruit"] != wanted.fruit:
        store.close()
        raise ValueError(
            f"{out} holds {attrs['fruit']} episodes, not {wanted.fruit}; choose another --out"
        )
    return store


def _add_step(
    steps: dict[str, list], observation: Observation, sent: np.ndarray, config: RecordConfig
) -> None:
    """One tick at the store's image sizes (resized now: a minute of full-size frames
    would not fit in memory)."""
    frame = observation.as_policy_input()
    steps["wrist_rgb"].append(resize_square(frame["wrist_rgb"], config.image_size))
    for key in TACTILE_KEYS:
        steps[key].append(resize_square(frame[key], config.tactile_size))
    steps["pose"].append(frame["pose"].astype(np.float32))
    steps["action"].append(np.asarray(sent, dtype=np.float32))


def record(
    robot: Robot,
    teleop: Teleoperator,
    out: str | Path,
    config: RecordConfig | None = None,
    *,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    say: Callable[[str], None] | None = _say,
) -> dict[str, Any]:
    """Record up to ``config.episodes`` episodes of ``teleop`` on a connected ``robot``
    into the store ``out`` (created, or appended to); ``clock`` and ``sleep`` pace the
    ticks (a test passes a simulated pair), ``say`` tells the operator what happens."""
    config = config or RecordConfig()
    say = say or (lambda message: None)
    out = Path(out)
    store = _open_store(out, _store_config(robot, teleop, config))
    seeds = store.episode_seed
    seed = int(seeds.max()) + 1 if len(seeds) else config.seed
    safety = SafetyLayer(config.safety, robot.control_hz)
    keyed = hasattr(teleop, "wait_event")
    kept, dropped, quit = 0, 0, False
    if keyed:
        say(f"keys: {KEY_HELP}")
    try:
        while kept < config.episodes and not quit:
            if keyed:
                say(f"episode {store.n_episodes}: press Enter to start")
                event = teleop.wait_event()
                if event is Event.QUIT:
                    break
                if event is not Event.START_STOP:
                    continue
            safety.reset()
            observation = robot.start_episode(seed)
            start = getattr(teleop, "start_episode", None)
            if start is not None:
                start(observation)
            say(f"episode {store.n_episodes} (seed {seed}) recording")
            steps, end = _run_episode(robot, teleop, safety, observation, config, clock, sleep)
            quit = end == "quit"
            info = getattr(robot, "info", {})
            success = bool(info.get("is_success", True))
            ticks = len(steps["pose"])
            if end in ("discarded", "quit") or not ticks or not (success or config.keep_failed):
                dropped += 1
                why = end if end in ("discarded", "quit") else "failed" if ticks else "empty"
                say(f"episode not stored ({why}, {ticks} ticks)")
            else:
                record = {
                    "success": success,
                    "seed": seed,
                    "steps": ticks,
                    "ended": end,
                    "teleop": type(teleop).__name__,
                    "safety_stop": None if safety.stop is None else asdict(safety.stop),
                }
                for key in ("fruit", "dropped"):
                    if key in info:
                        record[key] = info[key]
                if "bruise_fraction" in info:
                    record["bruise_pct"] = 100.0 * float(info["bruise_fraction"])
                references = {key: observation.references[key] for key in TACTILE_KEYS}
                store.append_episode(
                    {key: np.stack(values) for key, values in steps.items()},
                    {k: resize_square(v, config.tactile_size) for k, v in references.items()},
                    record,
                )
                kept += 1
                say(f"episode {store.n_episodes - 1} stored ({end}, {ticks} ticks)")
            seed += 1
    finally:
        store.close()
    return {
        "path": str(out),
        "episodes": store.n_episodes,
        "frames": store.n_frames,
        "kept": kept,
        "not_stored": dropped,
        "safety_stops": [asdict(s) for s in safety.stops],
        "complete": kept >= config.episodes,
    }


def _run_episode(
    robot: Robot,
    teleop: Teleoperator,
    safety: SafetyLayer,
    observation: Observation,
    config: RecordConfig,
    clock: Callable[[], float],
    sleep: Callable[[float], None],
) -> tuple[dict[str, list], str]:
    """Ticks of one episode until a key, the robot or the tick limit ends it: the stored
    keys' per-tick values (the observation, the target sent) and how it ended."""
    period = 1.0 / robot.control_hz
    take_events = getattr(teleop, "take_events", list)
    steps: dict[str, list] = {key: [] for key in ("wrist_rgb", *TACTILE_KEYS, "pose", "action")}
    hold = observation.pose
    deadline = clock()
    for _ in range(config.max_ticks):
        target = teleop.get_action(observation)
        events = take_events()
        if events:  # the keys of this tick end the episode; nothing more is sent
            return steps, ENDS[events[0]]
        sent = robot.send_action(
            safety.check(hold if target is None else target, observation, clock())
        )
        _add_step(steps, observation, sent, config)
        hold = sent
        if getattr(robot, "done", False):
            return steps, "done"
        deadline += period
        sleep(max(0.0, deadline - clock()))
        observation = robot.get_observation()
    return steps, "max ticks"
