"""The paper's evaluation protocol (Section V) for one method on one fruit kind.

Per size class: ``fresh`` independent trials, each a fresh fruit, start pose and sampling
noise from its own seed (success, how it failed, hold force), then ``trials`` grasps of *one*
fruit instance, so damage builds up as in the paper (25 per strawberry, 50 per tomato, 20 per
blackberry): true bruise % and % stiffness kept after the last grasp, and how many of those
grasps succeeded. Success rates come with their 95 % Wilson interval.

The work is cut into units (a few fresh trials, or one whole regrasp series) whose records
are appended to ``records.jsonl`` as each unit finishes, in a fixed order: an interrupted run
resumes without repeating finished units, and ``jobs`` processes write the same file as one.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from dexfruit import __version__
from dexfruit.evaluation.config import EvaluateConfig, RolloutConfig
from dexfruit.evaluation.rollout import FAILURES, run_rollouts, success_interval
from dexfruit.files import atomic_output, claim_folder
from dexfruit.machine import cpu_name

FRESH_PER_UNIT = 4
"""Fresh trials per unit of work: what a crash can cost, and what `jobs` share out."""


@dataclass(frozen=True)
class Unit:
    """A piece of the protocol run in one go: fresh trials, or a whole regrasp series."""

    size: str
    kind: str  # "fresh" or "regrasp"
    seed: int
    episodes: int

    @property
    def key(self) -> tuple[str, str, int]:
        return (self.size, self.kind, self.seed)


def plan(config: EvaluateConfig) -> list[Unit]:
    """Every unit of the protocol, in the order their records are written."""
    seed, units = config.rollout.seed, []
    for size in config.sizes:
        for start in range(0, config.fresh, FRESH_PER_UNIT):
            n = min(FRESH_PER_UNIT, config.fresh - start)
            units.append(Unit(size, "fresh", seed + start, n))
        if config.trials:
            units.append(Unit(size, "regrasp", seed + config.fresh, config.trials))
    return units


def unit_rollout(rollout: RolloutConfig, unit: Unit) -> RolloutConfig:
    """The rollout that runs one unit's episodes (a regrasp series keeps its fruit)."""
    return replace(
        rollout,
        size=unit.size,
        seed=unit.seed,
        episodes=unit.episodes,
        same_fruit=unit.kind == "regrasp",
    )


def run_unit(
    rollout: RolloutConfig, unit: Unit, clip: Path | None = None, clip_episodes: int = 1
) -> list[dict]:
    """The records of one unit: one per episode, tagged with the unit; with ``clip``, a
    video of its first ``clip_episodes`` (wrist and both tactile views)."""
    config = unit_rollout(rollout, unit)
    report = run_rollouts(config, video_path=clip, video_episodes=clip_episodes, progress=False)
    return [
        {
            "size": unit.size,
            "kind": unit.kind,
            "unit_seed": unit.seed,
            # a fresh trial's own seed; a regrasp series' later grasps go on from its first
            "seed": unit.seed + (episode["episode"] if unit.kind == "fresh" else 0),
            **episode,
        }
        for episode in report["episodes"]
    ]


def _set_threads(threads: int) -> None:
    """Worker initialiser: share the cores out instead of every process taking them all."""
    import torch

    torch.set_num_threads(threads)


def _unit_key(record: dict) -> tuple[str, str, int]:
    return (record["size"], record["kind"], record["unit_seed"])


class Records:
    """``records.jsonl``: one JSON line per episode, appended unit by unit (one write each).

    A run killed mid-write leaves at most the last unit cut short, which opening for `units`
    cuts off, so that unit runs again in full.
    """

    def __init__(self, path: Path, units: list[Unit]) -> None:
        self.path = path
        self.lines: list[dict] = []
        if not path.exists():
            return
        data = path.read_bytes()
        lines = data.splitlines(keepends=True)
        if lines and not lines[-1].endswith(b"\n"):
            lines.pop()  # a torn last line, cut off below
        starts = [0]  # byte offset of each line, then of the end of the last whole one
        for number, line in enumerate(lines, 1):
            starts.append(starts[-1] + len(line))
            try:
                self.lines.append(json.loads(line))
            except json.JSONDecodeError as error:
                raise ValueError(f"{path}:{number} is not a JSON record ({error})") from error
        episodes = {u.key: u.episodes for u in units}
        counts: dict[tuple, int] = {}
        for number, record in enumerate(self.lines, 1):
            key = _unit_key(record)
            counts[key] = counts.get(key, 0) + 1
            if key not in episodes or counts[key] > episodes[key]:
                raise ValueError(
                    f"{path}:{number} is a record this evaluation does not plan ({key}, "
                    f"record {counts[key]}): the file was edited or comes from another run"
                )

        # Units are written whole and in order, so only the last can be short (a run killed
        # mid-write): cut it off with any torn line, and that unit runs again in full.
        def short(record: dict) -> bool:
            return counts[_unit_key(record)] < episodes[_unit_key(record)]

        keep = len(self.lines)
        while keep and short(self.lines[keep - 1]):
            keep -= 1
        if any(short(r) for r in self.lines[:keep]):
            raise ValueError(f"{path} has an unfinished unit before finished ones: edited?")
        if keep < len(self.lines) or len(data) > starts[len(self.lines)]:
            os.truncate(path, starts[keep])
            self.lines = self.lines[:keep]

    def done(self) -> set[tuple[str, str, int]]:
        """Keys of the units whose episodes are all recorded."""
        return {_unit_key(r) for r in self.lines}

    def append(self, records: list[dict]) -> None:
        with open(self.path, "a") as f:
            f.write("".join(json.dumps(r) + "\n" for r in records))
            f.flush()
            os.fsync(f.fileno())
        self.lines.extend(records)


def _results(
    rollout: RolloutConfig, units: list[Unit], clips: dict, jobs: int
) -> Iterator[tuple[Unit, list[dict]]]:
    """Each unit with its records, in the given order, from ``jobs`` processes; ``clips``
    maps a unit's key to (video path, episodes) for the units that film theirs."""
    if jobs == 1:
        for unit in units:
            yield unit, run_unit(rollout, unit, *clips.get(unit.key, (None, 1)))
        return
    import multiprocessing

    threads = max(1, (os.cpu_count() or 1) // jobs)
    # spawn, not fork: MuJoCo's EGL context and torch's thread pool do not survive a fork.
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(jobs, context, initializer=_set_threads, initargs=(threads,)) as pool:
        futures = [
            pool.submit(run_unit, rollout, unit, *clips.get(unit.key, (None, 1))) for unit in units
        ]
        for unit, future in zip(units, futures, strict=True):
            yield unit, future.result()


def evaluate(
    config: EvaluateConfig,
    out: str | Path,
    jobs: int = 1,
    clips: int = 1,
    progress: bool = True,
) -> dict:
    """Run (or resume) the protocol into ``out``; returns the summary (also summary.json).

    ``clips``: episodes filmed per size class (the first of its first unit) into
    ``out/clips/<size>.gif``, for `dexfruit report`.
    """
    if jobs < 1:
        raise ValueError(f"jobs must be at least 1, got {jobs}")
    if clips < 0:
        raise ValueError(f"clips must be 0 or more, got {clips}")
    out = Path(out)
    claim_folder(out, "config.json", asdict(config), "evaluation")
    units = plan(config)
    records = Records(out / "records.jsonl", units)
    done = records.done()
    pending = [u for u in units if u.key not in done]
    filmed = {}
    for size in config.sizes:
        first = next(u for u in units if u.size == size)
        if clips:
            filmed[first.key] = (out / "clips" / f"{size}.gif", min(clips, first.episodes))
    total = sum(u.episodes for u in units)
    with tqdm(
        total=total,
        initial=total - sum(u.episodes for u in pending),
        desc=f"evaluate {config.rollout.fruit}",
        unit="ep",
        disable=not progress,
    ) as bar:
        for unit, lines in _results(config.rollout, pending, filmed, jobs):
            records.append(lines)
            bar.update(unit.episodes)
    summary = summarize(config, records.lines)
    with atomic_output(out / "summary.json") as f:
        f.write(json.dumps(summary, indent=2).encode())
    return summary


def _mean(values) -> float | None:
    values = list(values)
    return float(np.mean(values)) if values else None


def _rate(successes: int, n: int) -> dict:
    """Successes of n attempts with the rate and its 95 % interval (None without any)."""
    return {
        "successes": successes,
        "attempts": n,
        "success_rate": successes / n if n else None,
        "success_ci95": success_interval(successes, n) if n else None,
    }


def format_failures(counts: dict[str, int]) -> str:
    """Failure counts of `summarize` as "18 knocked off, 3 dropped in transit"; "-" for none."""
    return ", ".join(f"{n} {kind}" for kind, n in counts.items() if n) or "-"


def format_regrasp(regrasp: dict | None) -> str:
    """A size class's regrasp series as "6/20 (30%, CI ...); bruise 7.17 %; stiffness 97.9 %"."""
    if not regrasp:
        return "-"
    stiffness = regrasp["stiffness_pct"]
    return f"{format_rate(regrasp)}; bruise {regrasp['bruise_pct']:.2f} %; stiffness " + (
        "-" if stiffness is None else f"{stiffness:.1f} %"
    )


def format_rate(rate: dict) -> str:
    """A rate of `summarize` as "21/24 (88%, CI 69%-96%)"; "-" without attempts."""
    if not rate["attempts"]:
        return "-"
    low, high = rate["success_ci95"]
    return (
        f"{rate['successes']}/{rate['attempts']} ({rate['success_rate']:.0%}, "
        f"CI {low:.0%}-{high:.0%})"
    )


def summarize(config: EvaluateConfig, records: list[dict]) -> dict:
    """Per size class and over all: success with its interval, failures, damage after the
    regrasp series. Records are matched to the plan, so their order does not matter."""
    by_unit: dict[tuple, list[dict]] = {}
    for r in records:
        by_unit.setdefault((r["size"], r["kind"], r["unit_seed"]), []).append(r)
    sizes, fresh_all = {}, []
    for size in config.sizes:
        units = [u for u in plan(config) if u.size == size]
        fresh = [r for u in units if u.kind == "fresh" for r in by_unit.get(u.key, [])]
        series = sorted(
            (r for u in units if u.kind == "regrasp" for r in by_unit.get(u.key, [])),
            key=lambda r: r["episode"],
        )
        fresh_all += fresh
        entry = {
            "fresh": _rate(sum(r["success"] for r in fresh), len(fresh)),
            "failures": {k: sum(r["failure"] == k for r in fresh) for k in FAILURES},
            "hold_force_n": _mean(r["hold_force_n"] for r in fresh),
            "bruise_pct_one_grasp": _mean(r["bruise_pct"] for r in fresh),
        }
        if series:
            last = series[-1]
            entry["regrasp"] = {
                **_rate(sum(r["success"] for r in series), len(series)),
                "bruise_pct": last["bruise_pct"],
                "stiffness_pct": last["stiffness_pct"] if config.stiffness else None,
                "failures": {k: sum(r["failure"] == k for r in series) for k in FAILURES},
            }
        sizes[size] = entry
    regrasps = [s["regrasp"] for s in sizes.values() if "regrasp" in s]
    overall = _rate(sum(r["success"] for r in fresh_all), len(fresh_all))
    if not fresh_all:  # only regrasp series: their grasps give the success, as in the paper
        overall = _rate(sum(g["successes"] for g in regrasps), sum(g["attempts"] for g in regrasps))
    return {
        "method": config.method,
        "fruit": config.rollout.fruit,
        **overall,
        "success_from": "fresh fruit" if fresh_all else "regrasps",
        "bruise_pct": _mean(g["bruise_pct"] for g in regrasps),
        "stiffness_pct": _mean(g["stiffness_pct"] for g in regrasps) if config.stiffness else None,
        "fresh": config.fresh,
        "trials": config.trials,
        "sizes": sizes,
        "complete": len(records) == sum(u.episodes for u in plan(config)),
        "provenance": provenance(config),
    }


def provenance(config: EvaluateConfig) -> dict:
    """Where the numbers come from: code version and commit, processor, the checkpoint (its
    training step and data fingerprint) and the whole config."""
    record = {
        "dexfruit": __version__,
        "commit": _commit(),
        "cpu": cpu_name(),
        "config": asdict(config),
    }
    if config.rollout.checkpoint:
        from dexfruit.policy.checkpoint import read_meta, resolve_checkpoint

        path = resolve_checkpoint(config.rollout.checkpoint)
        meta = read_meta(path)
        fingerprint = meta.get("fingerprint") or {}
        record["checkpoint"] = {
            "path": str(path),
            "variant": meta.get("variant"),
            "epoch": meta.get("epoch"),
            "step": meta.get("step"),
            "data": fingerprint.get("store_path"),
            "data_episodes": fingerprint.get("n_episodes"),
        }
    return record


def _commit() -> str | None:
    """The git commit of this code (+ "-dirty" with local changes); None outside a clone."""
    import subprocess

    root = Path(__file__).resolve().parents[3]

    def git(*args: str) -> str:
        done = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True)
        if done.returncode:
            raise OSError(done.stderr)
        return done.stdout.strip()

    try:
        head = git("rev-parse", "--short", "HEAD")
        dirty = git("status", "--porcelain", "--untracked-files=no")
    except OSError:
        return None
    return head + ("-dirty" if dirty else "")
