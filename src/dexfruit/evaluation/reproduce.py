"""`dexfruit reproduce`: the paper's study end to end, from demonstrations to the report page.

Stages, each cached in its own folder under ``out`` and resumed where it stopped:

1. ``models``: per fruit and policy variant, the shipped policy (``models/<fruit>/<variant>``)
   when the profile allows it and it fits the evaluation's cameras; otherwise expert demos
   (``demos/<fruit>.zarr``, `collect` resumes) and a training run (``runs/<fruit>-<variant>``,
   resumed from its last epoch).
2. ``evaluate``: the paper's protocol (`evaluate`) for every policy and baseline per fruit
   (``eval/<method>-<fruit>``, resumed per unit of trials).
3. ``scans``: the fruit of the first method's regrasp series on the first fruit (medium size),
   replayed on the evaluation's own seeds and scanned on a turntable before its first grasp
   and after its last (``scans/<fruit>-<method>/before|after``).
4. ``fruitsplat``: FruitSplat on both scans (known camera poses) and their comparison
   (``fruitsplat/<fruit>-<method>``): bruised share before vs after, against the truth.
5. ``report``: Table I, the results chart, clips and the FruitSplat section (``report/``).

Profiles (`PROFILES`): ``smoke`` trains a tiny policy and runs every stage in a few minutes
(the test suite), ``demo`` uses the shipped policy with a trimmed protocol (the README's main
job, minutes), ``quick`` the full protocol at cpu-profile sizes (hours, resumable) and
``paper`` the paper's policy settings (GPUs). The profile is saved as ``profile.json``; a
folder made by another profile is refused.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from dexfruit.evaluation.config import HELD_OUT_SEED, EvaluateConfig, RolloutConfig
from dexfruit.evaluation.protocol import evaluate, plan
from dexfruit.evaluation.report import build_report
from dexfruit.evaluation.rollout import run_rollouts
from dexfruit.files import atomic_output, claim_folder
from dexfruit.fruitsplat.pipeline import quick_run_config
from dexfruit.fruitsplat.pipeline import run as fruitsplat_run
from dexfruit.fruitsplat.report import compare_runs
from dexfruit.fruitsplat.train import quick_config as splat_quick_config
from dexfruit.policy.checkpoint import LAST, CheckpointError, read_meta, resolve_checkpoint
from dexfruit.policy.config import make_config
from dexfruit.sim.collect import collect
from dexfruit.sim.config import CollectConfig, ScanConfig
from dexfruit.sim.scan import scan_world

SHIPPED_MODELS = Path(__file__).resolve().parents[3] / "models"
"""The repository's ``models/`` folder (`dexfruit export-policy` writes what ships there)."""
SCAN_SIZE = "medium"
"""Size class of the scanned fruit: every kind has one."""
EARLY_CLOSE_DEMOS = CollectConfig(
    episodes=160,
    seed=2200,
    action_noise=0.002,
    gripper_noise=0.03,
    gripper_pause_rate=0.1,
    early_close_rate=0.6,
)
"""The demos the cpu-profile policies train on (docs/policy.md, "Recovery demos"); the fruit
is set per kind. Seeds 2200+ are training seeds; evaluation starts at `HELD_OUT_SEED`."""


@dataclass(frozen=True)
class ReproduceProfile:
    """Everything one `reproduce` run does; saved as ``out/profile.json``."""

    name: str
    fruits: tuple[str, ...] = ("strawberry", "tomato", "blackberry")
    variants: tuple[str, ...] = ("vision", "touch", "vision_touch", "dexfruit")
    """Learned policies, Table I's rows."""
    baselines: tuple[str, ...] = ("expert", "scripted-fixed")
    """Scripted controllers: the expert (the paper's teleoperated reference) and the
    fixed-width grasp without touch."""
    sizes: tuple[str, ...] = ()
    """Size classes to evaluate; () = each kind's own."""
    fresh: int = 24
    trials: int | None = None
    """Regrasps of one fruit per size class; None = the paper's counts."""
    shipped: bool = True
    """Use ``models/<fruit>/<variant>`` where it exists and fits; train the others."""
    demos: CollectConfig = EARLY_CLOSE_DEMOS
    image_size: int = RolloutConfig.image_size
    """Side (px) of the wrist and DenseTact frames of the demos and the evaluation."""
    policy_profile: str = "cpu"
    policy_overrides: dict[str, Any] = field(default_factory=dict)
    """`PolicyConfig` fields over the policy profile's, e.g. epochs; none: the recipe of
    the shipped policies."""
    scan_frames: int = 60
    scan_image_size: int = 160
    splat_steps: int = 2000
    clips: int = 1
    """Episodes filmed per size class and method."""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


PROFILES = {
    "smoke": ReproduceProfile(
        name="smoke",
        fruits=("strawberry",),
        variants=("dexfruit",),
        baselines=("scripted-fixed",),
        sizes=("medium",),
        fresh=1,
        trials=1,  # before and after one grasp: every stage runs, the fewest episodes
        shipped=False,
        demos=replace(EARLY_CLOSE_DEMOS, episodes=2, sizes=("medium",)),
        image_size=32,
        policy_overrides={"epochs": 1},
        scan_frames=16,
        scan_image_size=64,
        splat_steps=40,
    ),
    "demo": ReproduceProfile(
        name="demo",
        fruits=("strawberry",),
        variants=("dexfruit",),
        fresh=4,
        trials=5,
        scan_frames=40,
        scan_image_size=128,
        splat_steps=600,
    ),
    "quick": ReproduceProfile(name="quick"),
    "paper": ReproduceProfile(name="paper", shipped=False, policy_profile="paper"),
}
STAGES = ("models", "evaluate", "scans", "fruitsplat", "report")


def _say(stage: str, text: str) -> None:
    print(f"[{STAGES.index(stage) + 1}/{len(STAGES)} {stage}] {text}", flush=True)


def shipped_policy(
    fruit: str, variant: str, image_size: int, models: Path = SHIPPED_MODELS
) -> Path | None:
    """``models/<fruit>/<variant>`` if it holds that variant trained on ``image_size`` px
    frames (the evaluation's cameras), else None."""
    path = models / fruit / variant
    try:
        meta = read_meta(path)
    except CheckpointError:
        return None
    shapes = [spec["shape"] for spec in meta["fingerprint"]["keys"].values()]
    images = [s for s in shapes if len(s) == 3]
    fits = all(s[0] == image_size for s in images)
    return path if meta.get("variant") == variant and fits else None


def _trained_policy(
    profile: ReproduceProfile, fruit: str, variant: str, out: Path, progress: bool
) -> Path:
    """Collect the demos (resumed) and train (resumed) until the run has all its epochs."""
    from dexfruit.policy.train import train  # torch training: only when a model is missing

    store = out / "demos" / f"{fruit}.zarr"
    _say("models", f"{fruit}/{variant}: demos in {store}")
    size = profile.image_size
    demos = replace(profile.demos, fruit=fruit, image_size=size, tactile_size=size)
    summary = collect(demos, store, progress=progress)
    if not summary["complete"]:
        raise RuntimeError(f"the expert gave up collecting {fruit} demos in {store}")
    config = make_config(profile.policy_profile, variant=variant, **profile.policy_overrides)
    run = out / "runs" / f"{fruit}-{variant}"
    last = run / "checkpoints" / LAST
    if last.is_symlink() and read_meta(resolve_checkpoint(run))["epoch"] + 1 >= config.epochs:
        return run
    if not last.is_symlink() and run.exists():
        shutil.rmtree(run)  # killed before its first checkpoint: nothing to keep
    _say("models", f"{fruit}/{variant}: training {run} ({config.epochs} epochs)")
    train(config, store, run, resume=last.is_symlink(), progress=progress)
    return run


def _evaluation(profile: ReproduceProfile, fruit: str, method: str, checkpoint: Path | None):
    rollout = RolloutConfig(
        controller=RolloutConfig.controller if checkpoint else method,
        fruit=fruit,
        seed=HELD_OUT_SEED,
        image_size=profile.image_size,
        tactile_size=profile.image_size,
        checkpoint=str(checkpoint) if checkpoint else None,
    )
    return EvaluateConfig(
        rollout=rollout, sizes=profile.sizes, fresh=profile.fresh, trials=profile.trials
    )


def _scan_handled_fruit(
    evaluation: EvaluateConfig, method: str, profile: ReproduceProfile, out: Path, progress: bool
) -> tuple[Path, Path, int]:
    """Scans of the fruit of one regrasp series, before its first grasp and after its last.

    The series is replayed on the evaluation's own unit seed: episodes are deterministic
    for fixed seeds, so the scanned fruit is the one whose records the evaluation holds.
    """
    size = SCAN_SIZE if SCAN_SIZE in evaluation.sizes else evaluation.sizes[0]
    unit = next(u for u in plan(evaluation) if u.size == size and u.kind == "regrasp")
    folder = out / "scans" / f"{evaluation.rollout.fruit}-{method}"
    before, after = folder / "before", folder / "after"
    if (after / "ground_truth.json").exists():
        return before, after, unit.episodes
    for stale in (before, after):
        shutil.rmtree(stale, ignore_errors=True)  # an interrupted replay starts over
    config = ScanConfig(frames=profile.scan_frames, image_size=profile.scan_image_size)

    def scan(world, episodes_done: int) -> None:
        scan_world(world, before if episodes_done == 0 else after, config, progress)

    rollout = replace(
        evaluation.rollout, size=size, seed=unit.seed, episodes=unit.episodes, same_fruit=True
    )
    _say("scans", f"replaying {unit.episodes} regrasps of one {size} {rollout.fruit} ({method})")
    run_rollouts(rollout, progress=progress, on_fruit=scan)
    return before, after, unit.episodes


def _fruitsplat(
    before: Path, after: Path, profile: ReproduceProfile, out: Path, progress: bool
) -> Path:
    """FruitSplat on both scans with their known poses, then before vs after."""
    train = splat_quick_config(steps=profile.splat_steps)
    runs = {}
    for label, scan in (("before", before), ("after", after)):
        run_dir = out / label
        runs[label] = run_dir
        if (run_dir / "report.json").exists():
            continue
        config = quick_run_config(
            n_frames=profile.scan_frames,
            poses=str(scan / "transforms.json"),
            train=train,
        )
        _say("fruitsplat", f"{label}: {scan} -> {run_dir}")
        fruitsplat_run(scan / "images", run_dir, config, progress=progress, overwrite=True)
    compare_runs(runs["before"], runs["after"], out)
    truth = {
        label: json.loads((scan / "ground_truth.json").read_text())["bruised_surface_pct"]
        for label, scan in (("before", before), ("after", after))
    }
    compared = json.loads((out / "compare.json").read_text())
    summary = {
        "true_bruise_pct": truth,
        "fruitsplat_bruise_pct": {
            "before": compared["pre"]["bruise_pct"],
            "after": compared["post"]["bruise_pct"],
        },
        "psnr": {"before": compared["pre"]["psnr"], "after": compared["post"]["psnr"]},
        "frames": {
            "before": str(before / "images" / "frame_00000.png"),
            "after": str(after / "images" / "frame_00000.png"),
        },
    }
    with atomic_output(out / "summary.json") as f:
        f.write(json.dumps(summary, indent=2).encode())
    return out


def reproduce(
    profile: ReproduceProfile,
    out: str | Path,
    jobs: int = 1,
    progress: bool = True,
    models: Path = SHIPPED_MODELS,
) -> Path:
    """Run (or resume) every stage into ``out``; returns the report's ``index.html``."""
    out = Path(out)
    claim_folder(out, "profile.json", profile.to_dict(), "reproduce run")
    checkpoints: dict[tuple[str, str], Path] = {}
    for fruit in profile.fruits:
        for variant in profile.variants:
            path = (
                shipped_policy(fruit, variant, profile.image_size, models)
                if profile.shipped
                else None
            )
            if path is None:
                path = _trained_policy(profile, fruit, variant, out, progress)
            else:
                _say("models", f"{fruit}/{variant}: shipped {path}")
            checkpoints[fruit, variant] = path

    evaluations: list[Path] = []
    scanned: tuple[EvaluateConfig, str] | None = None
    for fruit in profile.fruits:
        for method in (*profile.variants, *profile.baselines):
            config = _evaluation(profile, fruit, method, checkpoints.get((fruit, method)))
            folder = out / "eval" / f"{method}-{fruit}"
            _say("evaluate", f"{method} on {fruit} -> {folder}")
            evaluate(config, folder, jobs=jobs, clips=profile.clips, progress=progress)
            evaluations.append(folder)
            if scanned is None and config.trials:
                scanned = (config, method)

    fruitsplat_dirs = []
    if scanned is not None:
        config, method = scanned
        before, after, _ = _scan_handled_fruit(config, method, profile, out, progress)
        splat_dir = out / "fruitsplat" / f"{config.rollout.fruit}-{method}"
        fruitsplat_dirs.append(_fruitsplat(before, after, profile, splat_dir, progress))
    _say("report", f"{out / 'report'}")
    return Path(build_report(evaluations, out / "report", fruitsplat_dirs)["index"])
