"""How well does the observation window determine the expert's action chunk?

A plain regressor (MLP, MSE) learns the executed part of the action chunk (wrist xyz and
jaw, chunk steps 1-8 as a policy runs them) from what a policy could know at best: the two
measured poses, the privileged fruit state seen from the tool and both sensors' log
contact energy. Whatever error it keeps on held-out episodes is ambiguity in the demos
(hidden state such as a per-episode speed the window cannot show), which no policy,
diffusion or not, can remove. The error is split by phase: far from the fruit, near it
before contact, and touching.

    python bench/action_predictability.py data/strawberry-mixed.zarr [more.zarr ...]

Needs stores recorded with the privileged fruit state (`dexfruit collect` records it).

``--rollouts N`` then runs that regressor as a policy in the simulator (N fresh strawberries
per size on seeds from 1000, which no demo uses; ``--execute K`` chunk steps per
prediction): a closed-loop check of the demos and the loop with neither perception nor
diffusion sampling in the way. That figure depends on the regressor's own ``--seed`` far
more than its held-out error does (45, 7 and 13 of 72 for seeds 0-2 on the same 80 demos,
docs/policy.md): compare demo sets over several seeds.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from dexfruit.data import EpisodeStore
from dexfruit.data.sampler import train_val_split
from dexfruit.policy.config import PolicyConfig
from dexfruit.policy.dataset import chunk_steps
from dexfruit.policy.model import log_energy
from dexfruit.policy.preprocess import tool_relative_state
from dexfruit.privileged import FRUIT_STATE_KEY
from dexfruit.rotations import matrix_to_rot6d
from dexfruit.tactile import tactile_energies

TARGET_DIMS = [0, 1, 2, 9]
"""Wrist xyz and jaw closure: the rotation is constant in these demos."""
NEAR = 0.03
"""Within this distance (m) of the grasp point the wrist is "near" the fruit."""


def relative_columns(relative_dims: tuple[int, ...]) -> list[int]:
    """Columns of the (wrist xyz, jaw) targets for pose dimensions given as in
    `PolicyConfig.relative_dims`."""
    unknown = set(relative_dims) - set(TARGET_DIMS)
    if unknown:
        raise ValueError(f"relative dims must be among {TARGET_DIMS}, got {sorted(unknown)}")
    return [TARGET_DIMS.index(d) for d in relative_dims]


def windows(
    store: EpisodeStore, mask: np.ndarray, config: PolicyConfig, relative: tuple[int, ...] = ()
):
    """Features (two steps) and chunk targets (horizon, 4) of every step of the episodes;
    the targets of the pose dimensions in ``relative`` are offsets from the latest measured
    pose, as `PolicyConfig.relative_dims` makes them for a policy."""
    n = store.n_frames
    pose, action = store.array("pose")[:n], store.array("action")[:n]
    state, energy = store.array(FRUIT_STATE_KEY)[:n], store.array("contact_energy")[:n]
    features, targets = [], []
    for episode in np.flatnonzero(mask):
        s = store.episode_slice(int(episode))
        p = pose[s]
        log_e = log_energy(torch.from_numpy(energy[s]), config.tau).numpy()
        step = np.concatenate([p[:, TARGET_DIMS], tool_relative_state(state[s], p), log_e], 1)
        chunk = chunk_steps(len(p), config)
        features.append(step[chunk[:, : config.n_obs_steps]].reshape(len(p), -1))
        target = action[s][chunk][..., TARGET_DIMS]
        columns = relative_columns(relative)
        latest = p[chunk[:, config.n_obs_steps - 1]][:, None, TARGET_DIMS]
        target[..., columns] -= latest[..., columns]
        targets.append(target)
    return torch.from_numpy(np.concatenate(features)), torch.from_numpy(np.concatenate(targets))


class RegressorPolicy:
    """The regressor as a controller: the latest two observations -> ``execute`` actions."""

    def __init__(
        self, net, scales, config: PolicyConfig, execute: int, relative: tuple[int, ...] = ()
    ) -> None:
        from dexfruit.sim.world import TOP_DOWN

        self.net, self.scales, self.config, self.execute = net, scales, config, execute
        self.relative = relative
        self.relative_columns = relative_columns(relative)
        self.rot6d = matrix_to_rot6d(TOP_DOWN)

    def reset(self, obs: dict, info: dict, rng=None) -> None:
        self.history, self.queue = [obs] * self.config.n_obs_steps, []

    def predict(self, x: torch.Tensor) -> torch.Tensor:
        """Chunks (N, horizon, 4) in real units for window features (N, F)."""
        x_mean, x_std, y_mean, y_std = self.scales
        with torch.no_grad():
            return self.net((x - x_mean) / x_std).view(len(x), *y_mean.shape) * y_std + y_mean

    def features(self, obs: dict) -> np.ndarray:
        """One observation's features, as `windows` computes them for a store's steps."""
        energy = torch.tensor(tactile_energies(obs), dtype=torch.float32)
        pose = obs["pose"].astype(np.float32)[None]
        state = tool_relative_state(obs[FRUIT_STATE_KEY][None], pose)[0]
        return np.concatenate([pose[0, TARGET_DIMS], state, log_energy(energy, self.config.tau)])

    def act(self, obs: dict, dt: float = 0.1) -> np.ndarray:
        self.history = [*self.history[1:], obs]
        if not self.queue:
            x = torch.from_numpy(np.concatenate([self.features(o) for o in self.history]))
            chunk = self.predict(x[None])[0].numpy()
            columns = self.relative_columns
            chunk[:, columns] += obs["pose"][TARGET_DIMS][columns]
            start = self.config.n_obs_steps - 1
            self.queue = [
                np.concatenate([c[:3], self.rot6d, [np.clip(c[3], 0.0, 1.0)]])
                for c in chunk[start : start + self.execute]
            ]
        return self.queue.pop(0)


def closed_loop(policy: RegressorPolicy, episodes: int) -> None:
    from dexfruit.evaluation.config import RolloutConfig
    from dexfruit.evaluation.rollout import run_rollouts

    total = 0
    print(f"\nclosed loop, {policy.execute} of each chunk's actions executed:")
    print("| size | success | failures |\n|---|---|---|")
    for size in ("small", "medium", "large"):
        config = RolloutConfig(controller="regressor", size=size, episodes=episodes, seed=1000)
        report = run_rollouts(config, progress=False, controller=policy)
        total += report["successes"]
        failures = ", ".join(f"{n} {k}" for k, n in report["failures"].items() if n)
        print(f"| {size} | {report['successes']}/{episodes} | {failures} |")
    print(f"| all | {total}/{3 * episodes} | |")


def fit_regressor(
    x: torch.Tensor,
    y: torch.Tensor,
    config: PolicyConfig,
    seed: int,
    steps: int,
    execute: int,
    relative: tuple[int, ...] = (),
) -> RegressorPolicy:
    """An MLP (two hidden layers of 512) fitted with MSE on standardised chunks (AdamW 1e-3,
    batches of 256), as a controller that executes ``execute`` chunk steps."""
    torch.manual_seed(seed)
    x_mean, x_std = x.mean(0), x.std(0) + 1e-6
    y_mean, y_std = y.mean(0), y.std(0) + 1e-6
    net = torch.nn.Sequential(
        torch.nn.Linear(x.shape[1], 512),
        torch.nn.Mish(),
        torch.nn.Linear(512, 512),
        torch.nn.Mish(),
        torch.nn.Linear(512, y[0].numel()),
    )
    optimizer = torch.optim.AdamW(net.parameters(), lr=1e-3)
    for _ in range(steps):
        i = torch.randint(0, len(x), (256,))
        pred = net((x[i] - x_mean) / x_std).view_as(y[i])
        loss = ((pred - (y[i] - y_mean) / y_std) ** 2).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return RegressorPolicy(net, (x_mean, x_std, y_mean, y_std), config, execute, relative)


def measure(
    path: str, steps: int, seed: int, rollouts: int, execute: int, relative: tuple[int, ...]
) -> None:
    config = PolicyConfig()  # the window and horizon every policy uses
    store = EpisodeStore.open(path, mode="r")
    train, val = train_val_split(store.n_episodes, config.val_ratio, config.seed)
    xt, yt = windows(store, train, config, relative)
    xv, yv = windows(store, val, config, relative)
    started = time.perf_counter()
    policy = fit_regressor(xt, yt, config, seed, steps, execute, relative)
    pred = policy.predict(xv)
    executed = slice(config.n_obs_steps - 1, config.n_obs_steps - 1 + config.n_action_steps)
    error = ((pred - yv) ** 2)[:, executed].numpy()
    position, jaw = error[..., :3].sum(-1).mean(1), error[..., 3].mean(1)
    now = xv[:, -10:].numpy()  # the latest step's features
    distance = np.linalg.norm(now[:, 4:7], axis=1)
    touching = (now[:, 8:10] > 0).all(1)
    print(
        f"\n{path}: {store.n_episodes} episodes ({int(val.sum())} held out), "
        f"{steps} steps in {time.perf_counter() - started:.0f} s"
    )
    print("| windows | share | wrist RMS error (mm) | jaw RMS error (closure) |")
    print("|---|---|---|---|")
    phases = {
        "all": np.ones(len(now), dtype=bool),
        f"far (> {NEAR * 100:.0f} cm from the grasp point), no touch": (distance > NEAR)
        & ~touching,
        "near, before contact": (distance <= NEAR) & ~touching,
        "both sensors touching": touching,
    }
    for name, mask in phases.items():
        if mask.any():
            print(
                f"| {name} | {mask.mean():.2f} | {1000 * np.sqrt(position[mask].mean() / 3):.1f} "
                f"| {np.sqrt(jaw[mask].mean()):.3f} |"
            )
    if rollouts:
        closed_loop(policy, rollouts)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("stores", nargs="+", help="episode stores with the fruit state")
    parser.add_argument("--steps", type=int, default=4000, help="regressor training steps")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rollouts", type=int, default=0, help="closed-loop fruit per size")
    parser.add_argument("--execute", type=int, default=8, help="chunk steps run per prediction")
    parser.add_argument(
        "--relative-dims",
        type=int,
        nargs="*",
        default=(),
        help="pose dimensions (of 0 1 2 9: wrist xyz, jaw) predicted as offsets from the "
        "latest measured pose, as a policy's --relative-dims",
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    for path in args.stores:
        measure(path, args.steps, args.seed, args.rollouts, args.execute, tuple(args.relative_dims))


if __name__ == "__main__":
    main()
