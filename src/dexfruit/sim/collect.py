"""Record expert demonstrations in the simulator into an episode store.

The demonstrator is the tactile grasp (`controllers.expert`); every episode draws its
fruit instance and size class (mixed by default), start pose and speed. Each step records what a
policy will see (wrist and tactile images, the measured pose) and what the expert
commanded (the 10-D action), plus contact force, bruise fraction and success.

With ``action_noise`` the wrist is pushed off the expert's path by smooth noise, on
every axis (along the jaw only while the jaw is open), while the expert's own commands
are recorded (DART, Laskey et al. 2017):
the store then holds states a little off the demonstrated path labelled with the way
back, which a cloned policy needs so that its small errors do not compound into a
knocked-off fruit. ``gripper_noise`` and ``gripper_pause_rate`` do the same for the
jaw before it touches: the executed closure wanders and now and then stalls in free
air, and the label is the expert's, which closes on from where the jaw is. Without
them no demo ever shows a jaw stopped short of the fruit, the state a policy's
undershooting draw leaves it in.

Episodes are written only when finished, through the store's crash-safe append, so
a killed run keeps every finished episode; running the same command again resumes
after the last stored episode's seed.
"""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
from tqdm import tqdm

from dexfruit.data.store import OBSERVATION_KEYS, EpisodeStore, KeySpec, StoreConfig, store_info
from dexfruit.privileged import FRUIT_STATE_DIM, FRUIT_STATE_KEY
from dexfruit.sim.config import CollectConfig
from dexfruit.sim.controllers import Phase, expert, obs_rotation
from dexfruit.sim.env import PickPlaceEnv
from dexfruit.tactile import TACTILE_KEYS, reference_key

EXTRA_KEYS = {
    FRUIT_STATE_KEY: KeySpec("float32", (FRUIT_STATE_DIM,)),
    "contact_force": KeySpec("float32", (2,)),
    "bruise_fraction": KeySpec("float32", ()),
    "is_success": KeySpec("bool", ()),
}


class SmoothNoise:
    """First-order (Ornstein-Uhlenbeck) noise with stationary std ``std`` per axis.

    Off (decaying smoothly to zero, never jumping) while a finger touches the fruit: a
    push then would knock the fruit off its cradle and teach nothing.
    """

    def __init__(
        self,
        std: float,
        time_constant: float,
        dt: float,
        rng: np.random.Generator,
        at_rest: bool = False,
    ):
        """``at_rest``: start at zero, for noise that switches on mid-episode, instead of a
        draw from the stationary spread."""
        self.std, self.keep, self.rng = std, float(np.exp(-dt / time_constant)), rng
        self.value = rng.normal(0.0, std, 3) if std > 0 and not at_rest else np.zeros(3)

    def step(self, touching: bool) -> np.ndarray:
        if self.std > 0:
            fresh = self.rng.normal(0.0, self.std, 3)
            self.value = self.keep * self.value
            if not touching:
                self.value += np.sqrt(1 - self.keep**2) * fresh
        return self.value


class JawPerturbation:
    """Executed jaw command = expert's + smooth noise, with occasional stalls, in free air.

    Touching (either sensor at contact), stalls end and the noise fades out smoothly (as
    `SmoothNoise` does): a perturbed squeeze would bruise or drop the fruit and teach
    nothing, and a jump at first contact would slam the jaw.
    """

    def __init__(
        self,
        std: float,
        pause_rate: float,
        time_constant: float,
        dt: float,
        rng,
        early_close_share: float = 0.0,
    ) -> None:
        self.noise = SmoothNoise(std, time_constant, dt, rng)
        self.pause_rate, self.rng = pause_rate, rng
        # Closure held during the descent, as a share of the fruit's contact closure.
        self.early_close_share = early_close_share
        self.paused_for, self.executed = 0, 0.0

    def step(self, command: float, touching: bool, floor: float = 0.0) -> float:
        """The executed closure for the expert's `command`, at least `floor` (an early
        close)."""
        offset = float(self.noise.step(touching)[0])
        if touching:
            self.paused_for = 0
        elif self.paused_for == 0 and self.pause_rate > 0 and self.rng.random() < self.pause_rate:
            self.paused_for = int(self.rng.integers(1, 5))
        if self.paused_for > 0:
            self.paused_for -= 1
        else:
            self.executed = float(np.clip(command + offset, 0.0, 1.0))
        return max(self.executed, floor)


JAW_CLOSING = 0.1
"""Measured closure above which the jaw is closing on (or holding) the fruit: DART's push
along the jaw axis fades out from there, since a finger pushed sideways into the fruit
rolls it off its cradle (small tomatoes: over half the demos failed with it on)."""


def _record_episode(
    env: PickPlaceEnv,
    controller,
    seed: int,
    size: str,
    rng,
    wrist_noise: tuple[SmoothNoise, SmoothNoise, SmoothNoise],
    jaw: JawPerturbation,
):
    """One episode; ``wrist_noise`` = (push across the jaw axis, push along it, vertical
    push while the jaw closes on and squeezes the fruit)."""
    obs, info = env.reset(seed=seed, options={"size": size})
    controller.reset(obs, info, rng)
    across_noise, along_noise, hold_noise = wrist_noise
    references = {k: obs[reference_key(k)] for k in TACTILE_KEYS}
    contact_closure = 1.0 - info["fruit"]["width"] / env.world.catalogue.gripper.max_opening
    early_close = jaw.early_close_share * contact_closure
    steps: dict[str, list] = {k: [] for k in ("action", *OBSERVATION_KEYS, *EXTRA_KEYS)}
    while True:
        action = controller.act(obs, 1.0 / env.config.control_hz)
        for key in OBSERVATION_KEYS:
            steps[key].append(obs[key])
        steps["action"].append(action)
        executed = action.copy()
        touching = bool((info["tactile_energy"] >= controller.config.feel).any())
        closing = bool(obs["pose"][9] > JAW_CLOSING)
        axis = obs_rotation(obs)[:, 1]
        across, along = across_noise.step(touching), along_noise.step(touching or closing)
        executed[:3] += across - across.dot(axis) * axis + along.dot(axis) * axis
        # on only while the expert holds the grasp height with the jaw on the fruit
        squeezing = controller.phase in (Phase.CLOSE, Phase.SQUEEZE)
        executed[2] += hold_noise.step(not squeezing)[2]
        descending = controller.phase is Phase.DESCEND
        executed[9] = jaw.step(float(action[9]), touching, early_close if descending else 0.0)
        obs, _, terminated, truncated, info = env.step(executed)
        steps["contact_force"].append(info["contact_force"])
        steps["bruise_fraction"].append(info["bruise_fraction"])
        steps["is_success"].append(info["is_success"])
        if terminated or truncated:
            break
    episode = {k: np.asarray(v) for k, v in steps.items()}
    for key in ("pose", "action", FRUIT_STATE_KEY, "contact_force", "bruise_fraction"):
        episode[key] = episode[key].astype(np.float32)
    record = {
        "success": bool(info["is_success"]),
        "seed": seed,
        "fruit": info["fruit"],
        "bruise_pct": 100.0 * info["bruise_fraction"],
        "dropped": bool(info["dropped"]),
        "steps": len(episode["pose"]),
        "action_noise": across_noise.std,
        "hold_noise": hold_noise.std,
        "gripper_noise": jaw.noise.std,
        "gripper_pause_rate": jaw.pause_rate,
        "early_close": early_close,
    }
    return episode, references, record


def collect(config: CollectConfig, out: str | Path, progress: bool = True) -> dict:
    """Collect demonstrations into `out` (created, or resumed if it exists)."""
    env = PickPlaceEnv(
        fruit=config.fruit,
        size=(config.sizes or ("medium",))[0],
        max_steps=config.max_steps,
        image_size=config.image_size,
        tactile_size=config.tactile_size,
        start_spread=config.start_spread,
        tactile_config=config.tactile_config,
        privileged_state=True,
    )
    spec = env.world.catalogue.fruit(config.fruit)
    sizes = config.sizes or tuple(spec.sizes)
    for size in sizes:
        spec.size_class(size)
    out = Path(out)
    if out.exists():
        store = EpisodeStore.open(out, mode="a")
        attrs = store.attrs
        spread = attrs.get("world", {}).get("start_spread", 0.0)
        sensor = attrs.get("world", {}).get("tactile_config")
        if (
            attrs.get("fruit") != config.fruit
            or store.schema["wrist_rgb"].shape[0] != config.image_size
            or spread != config.start_spread
            or sensor != config.tactile_config
        ):
            store.close()
            raise ValueError(
                f"{out} holds {attrs.get('fruit')} episodes at "
                f"{store.schema['wrist_rgb'].shape[0]} px with start spread {spread} m and "
                f"sensor config {sensor}; choose another --out to collect {config.fruit} at "
                f"{config.image_size} px with {config.start_spread} m and {config.tactile_config}"
            )
        seeds = store.episode_seed
        attempts_done = int(seeds.max() - config.seed + 1) if len(seeds) else 0
    else:
        store_config = StoreConfig(
            image_size=config.image_size,
            tactile_size=config.tactile_size,
            control_hz=env.config.control_hz,
            source="sim",
            fruit=config.fruit,
            sizes=sizes,
            extra_keys=EXTRA_KEYS,
            attrs={"collect": asdict(config), "world": asdict(env.config)},
        )
        store = EpisodeStore.create(out, store_config)
        attempts_done = 0
    controller = expert(env.world.catalogue, spec, config.speed_spread)
    max_attempts = int(np.ceil(config.episodes * config.max_attempts_factor))
    kept = store.n_episodes
    attempts, successes, started = attempts_done, 0, time.perf_counter()
    bar = tqdm(
        total=config.episodes,
        initial=min(kept, config.episodes),
        desc="collect",
        unit="ep",
        disable=not progress,
    )
    while kept < config.episodes and attempts < max_attempts:
        seed = config.seed + attempts
        rng = np.random.default_rng([seed, 7])
        size = sizes[int(rng.integers(len(sizes)))]
        wrist_noise = tuple(
            SmoothNoise(
                std,
                config.noise_time_constant,
                1.0 / env.config.control_hz,
                np.random.default_rng([seed, stream]),
                at_rest=at_rest,
            )
            # across the jaw axis, along it, vertical while squeezing (at rest until then)
            for std, stream, at_rest in (
                (config.action_noise, 11, False),
                (config.action_noise, 17, False),
                (config.hold_noise, 23, True),
            )
        )
        early_rng = np.random.default_rng([seed, 19])
        early = early_rng.random() < config.early_close_rate
        jaw = JawPerturbation(
            config.gripper_noise,
            config.gripper_pause_rate,
            config.noise_time_constant,
            1.0 / env.config.control_hz,
            np.random.default_rng([seed, 13]),
            early_close_share=early_rng.uniform(0.3, 0.9) if early else 0.0,
        )
        episode, references, record = _record_episode(
            env, controller, seed, size, rng, wrist_noise, jaw
        )
        attempts += 1
        successes += record["success"]
        if record["success"] or config.keep_failed:
            store.append_episode(episode, references, record)
            kept += 1
            bar.update(1)
        bar.set_postfix(success=f"{successes / max(attempts - attempts_done, 1):.0%}")
    bar.close()
    store.close()
    env.close()
    elapsed = time.perf_counter() - started
    info = store_info(out)
    new_attempts = attempts - attempts_done
    return {
        "episodes": info["episodes"],
        "frames": info["frames"],
        "attempts": new_attempts,
        "success_rate": successes / new_attempts if new_attempts else float("nan"),
        "bytes_on_disk": info["bytes_on_disk"],
        "episodes_per_minute": 60.0 * new_attempts / elapsed if elapsed > 0 else 0.0,
        "path": str(out),
        "complete": kept >= config.episodes,
    }
