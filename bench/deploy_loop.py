"""Loop timing of `deploy` on the simulated robot: does the 10 Hz loop keep its ticks while
chunks are computed beside it?

For each setup, ``--episodes`` episodes of ``--max-ticks`` ticks on medium strawberries
(seeds from ``--seed``), the world's 96 px cameras, the safety layer on:

- ``cpu``: the shipped cpu-profile switch, models/strawberry/dexfruit, in this process;
- ``paper``: a paper-size policy (the paper profile of `dexfruit.policy.config`: resnet34 +
  resnet18 at 224 px, U-Net [256, 512, 1024], 16 DDIM steps), randomly initialised: its
  chunks take longer than the 0.8 s they cover on a CPU, which is the point;
- ``server``: the cpu policy behind ``dexfruit serve`` in another process on loopback
  (`RemotePolicy`), the protocol's cost.

Prints the processor, torch's thread count and a markdown table: tick lateness (how late
each tick started past its deadline), chunk latency (one prediction, end to end: for the
server, encoding and the round trip included), reserve ticks (ticks run on a chunk's
actions past its ``n_action_steps`` while the next chunk was late) and missed ticks (no
planned action left: the arm held). Each setup predicts once before its timed episodes
(`warm_up`). The randomly initialised paper-size policy wanders out of the workspace and
is stopped there; the loop holds and keeps predicting, so its timing stands.

    python bench/deploy_loop.py [--episodes 2] [--max-ticks 80] [--setups cpu paper server]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import torch

from dexfruit.machine import cpu_name
from dexfruit.policy import Policy
from dexfruit.policy.config import paper_config
from dexfruit.policy.model import DiffusionPolicy
from dexfruit.robot.sim_robot import SimRobot
from dexfruit.runtime.config import DeployConfig
from dexfruit.runtime.deploy import deploy
from dexfruit.runtime.policy_client import RemotePolicy

CHECKPOINT = Path(__file__).resolve().parents[1] / "models" / "strawberry" / "dexfruit"
SETUPS = ("cpu", "paper", "server")


@contextmanager
def served(checkpoint: Path) -> Iterator[RemotePolicy]:
    """``dexfruit serve`` on a port the system picks, in its own process, and a client."""
    command = [sys.executable, "-m", "dexfruit.cli", "serve", "--checkpoint", str(checkpoint)]
    process = subprocess.Popen(
        [*command, "--port", "0"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
    )
    try:
        for line in process.stdout:
            if match := re.match(r"listening on (\S+): ready", line):
                break
        else:
            raise RuntimeError(f"dexfruit serve exited ({process.wait()}) before it was ready")
        with RemotePolicy(match.group(1)) as remote:
            yield remote
    finally:
        process.terminate()
        process.wait()


@contextmanager
def policy_for(setup: str) -> Iterator[Policy | RemotePolicy]:
    if setup == "server":
        with served(CHECKPOINT) as remote:
            yield remote
    elif setup == "paper":
        torch.manual_seed(0)
        yield Policy(DiffusionPolicy(paper_config()))
    else:
        yield Policy.load(CHECKPOINT)


def warm_up(robot: SimRobot, policy: Policy | RemotePolicy, seed: int) -> None:
    """One prediction before the timed episodes: a policy's first call pays one-off costs
    (thread pools, allocations; 11 s once on a busy 2-core machine) that the loop would
    count as a chunk's latency, and its first observation would age past the safety
    layer's limit meanwhile."""
    window = [robot.start_episode(seed).as_policy_input()] * policy.config.n_obs_steps
    policy.predict(window)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--max-ticks", type=int, default=80)
    parser.add_argument("--seed", type=int, default=DeployConfig.seed)
    parser.add_argument("--setups", nargs="+", choices=SETUPS, default=list(SETUPS))
    parser.add_argument("--threads", type=int, help="torch threads here and in the server")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
        os.environ["OMP_NUM_THREADS"] = str(args.threads)  # the server process reads it
    config = DeployConfig(episodes=args.episodes, seed=args.seed, max_ticks=args.max_ticks)
    print(f"processor: {cpu_name()}; torch threads: {torch.get_num_threads()}")
    print(f"{args.episodes} episodes x {args.max_ticks} ticks at 10 Hz, medium strawberries\n")
    print(
        "| policy | chunk latency median / max (ms) | tick lateness median / p99 / max (ms) "
        "| reserve ticks | missed ticks | safety stops |"
    )
    print("|---|---|---|---|---|---|")
    robot = SimRobot()
    robot.connect()
    try:
        for setup in args.setups:
            with policy_for(setup) as policy:
                warm_up(robot, policy, config.seed)
                report = deploy(robot, policy, config, progress=False)
            late = report["tick_lateness_ms"]
            stops = ", ".join(s["reason"] for s in report["safety_stops"]) or "none"
            print(
                f"| {setup} | {report['median_latency_ms']:.0f} / {report['max_latency_ms']:.0f} "
                f"| {late['median']:.1f} / {late['p99']:.1f} / {late['max']:.1f} "
                f"| {report['reserve_ticks']} | {report['missed_ticks']} of {report['ticks']} "
                f"| {stops} |",
                flush=True,
            )
    finally:
        robot.disconnect()


if __name__ == "__main__":
    main()
