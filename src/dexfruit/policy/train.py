"""Training loop: one script for a laptop CPU and for ``accelerate launch`` on many GPUs.

``train(config, data_path, out_dir, resume)`` fits the normalizers on the training
episodes, trains with AdamW + cosine warm-up and an EMA copy (Diffusion Policy's recipe),
validates the EMA weights every ``val_every`` epochs, logs to TensorBoard (``out/tb``) and
``out/metrics.csv`` and writes ``out/checkpoints/epoch_NNNN`` + ``last`` every epoch
(periodic ones are kept). The run's state (weights, EMA, optimiser, schedule, epoch and
step) is one `TrainState`, which every checkpoint saves and ``resume`` restores. A
non-finite loss stops the run; ``last`` stays the last good one.
``init_from`` warm-starts a new run from another run's EMA weights (e.g. to fine-tune on a
larger store) with a fresh optimiser, schedule and normalisers fitted on the new data.
"""

from __future__ import annotations

import argparse
import copy
import csv
import math
import os
import shutil
import time
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import torch
from accelerate import Accelerator, PartialState
from diffusers.optimization import get_cosine_schedule_with_warmup
from safetensors.torch import load_file
from torch.utils.data import DataLoader
from torch.utils.tensorboard import SummaryWriter
from tqdm import tqdm

from dexfruit.data import validate_store
from dexfruit.policy.checkpoint import (
    LAST,
    CheckpointError,
    last_checkpoint,
    load_model,
    load_train_state,
    read_meta,
    resolve_checkpoint,
    save_checkpoint,
)
from dexfruit.policy.config import PolicyConfig, add_arguments, make_config, overrides_from_args
from dexfruit.policy.dataset import PolicyDataset, data_fingerprint, training_lowdim
from dexfruit.policy.model import ACTION_GROUPS, DiffusionPolicy
from dexfruit.policy.preprocess import collate
from dexfruit.privileged import FRUIT_STATE_KEY

RESUMABLE_CHANGES = frozenset(
    {"epochs", "num_workers", "frame_cache_mb", "checkpoint_every", "val_every", "extra"}
)
"""Config fields a resumed run may change; anything else would make it another model."""
METRICS = ("loss", *(f"mse_{name}" for name in ACTION_GROUPS))
DDP_SIZE_ONE_STRIDE_WARNING = (
    r"Grad strides do not match bucket view strides[\s\S]*?grad\.sizes\(\) = \[[^\]]*\b1\b"
)
"""DDP's stride warning for a gradient with a size-1 dimension (see `train`)."""


class TrainingDiverged(RuntimeError):
    """The loss became NaN or infinite; the run stopped, its last good checkpoint is kept."""


class EMA:
    """Exponential moving average of the weights with Diffusion Policy's warm-up schedule.

    decay(step) = clamp(1 - (1 + step / inv_gamma) ** -power, 0, max_decay), from step 0.
    """

    def __init__(self, model: DiffusionPolicy, config: PolicyConfig) -> None:
        self.model = copy.deepcopy(model).eval().requires_grad_(False)
        self.power, self.inv_gamma, self.max_decay = (
            config.ema_power,
            config.ema_inv_gamma,
            config.ema_max_decay,
        )
        self.step = 0

    def decay(self) -> float:
        value = 1 - (1 + self.step / self.inv_gamma) ** -self.power
        return max(0.0, min(value, self.max_decay))

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        decay = self.decay()
        averaged, current = list(self.model.parameters()), list(model.parameters())
        if len(averaged) != len(current):
            raise ValueError("EMA: the model has other parameters than its average")
        # One multi-tensor op per update instead of two per parameter (~100 of them).
        torch._foreach_mul_(averaged, decay)
        torch._foreach_add_(averaged, [p.detach() for p in current], alpha=1 - decay)
        for ema_b, b in zip(self.model.buffers(), model.buffers(), strict=True):
            ema_b.copy_(b)
        self.step += 1


@dataclass
class TrainState:
    """What every training step changes and `resume` restores, in one place (as gsplat's
    strategies hand their state back): the weights, their EMA copy, the optimiser, the LR
    schedule and where the run stands."""

    model: torch.nn.Module
    """The trained network, wrapped by accelerate (DDP) when several processes train."""
    ema: EMA
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    epoch: int = 0
    """The next epoch to run."""
    step: int = 0

    def resumable(self) -> dict[str, Any]:
        """What a checkpoint's ``train_state.pt`` holds beside its weights."""
        return {
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "step": self.step,
            "ema_step": self.ema.step,
        }

    def restore(self, checkpoint: Path) -> None:
        """Continue from ``checkpoint`` (its weights are loaded before accelerate wraps
        the model, so that every process starts from them)."""
        saved = load_train_state(checkpoint)
        self.ema.model.load_state_dict(load_file(checkpoint / "ema.safetensors"))
        self.ema.step = int(saved["ema_step"])
        self.optimizer.load_state_dict(saved["optimizer"])
        self.scheduler.load_state_dict(saved["scheduler"])
        self.step = int(saved["step"])
        self.epoch = int(read_meta(checkpoint)["epoch"]) + 1


def _worker_init(_: int) -> None:
    torch.set_num_threads(1)  # workers only decode and preprocess; leave cores to training


def _loader(dataset: PolicyDataset, config: PolicyConfig, shuffle: bool) -> DataLoader:
    generator = torch.Generator().manual_seed(config.seed)
    return DataLoader(
        dataset,
        batch_size=config.batch_size,
        shuffle=shuffle,
        drop_last=shuffle and len(dataset) > config.batch_size,
        num_workers=config.num_workers,
        collate_fn=collate,
        worker_init_fn=_worker_init if config.num_workers else None,
        persistent_workers=config.num_workers > 0,
        generator=generator,
    )


def _check_resumable(saved: PolicyConfig, requested: PolicyConfig) -> None:
    old, new = saved.to_dict(), requested.to_dict()
    changed = sorted(k for k in old if old[k] != new[k] and k not in RESUMABLE_CHANGES)
    if changed:
        raise CheckpointError(f"cannot resume: config fields {changed} differ from the run's")


ARCHITECTURE_FREE = RESUMABLE_CHANGES | {
    "lr",
    "betas",
    "weight_decay",
    "warmup_steps",
    "batch_size",
    "seed",
    "val_ratio",
    "augment",
    "profile",
}
"""Config fields a warm start (`init_from`) may change: training, not the network."""


def _warm_start(model: DiffusionPolicy, source: str | Path) -> None:
    """Copy another run's EMA weights into ``model``, keeping ``model``'s own normalisers.

    The dexfruit gate may differ from the donor's, so that the gate options can be tried
    from one trained model: encoders and U-Net carry over, a learned gate starts from its
    initialisation and a donor's learned gate is left behind.
    """
    donor, _ = load_model(source, variant=model.config.variant)
    old, new = donor.config.to_dict(), model.config.to_dict()
    free = ARCHITECTURE_FREE | {"gate"}
    changed = sorted(k for k in old if old[k] != new[k] and k not in free)
    if changed:
        raise CheckpointError(
            f"cannot initialise from {source}: its config differs in {changed} "
            "(a warm start needs the same network)"
        )
    switched_gate = new["gate"] != old["gate"]

    def carried(key: str) -> bool:
        return "_normalizer." not in key and not (switched_gate and key.startswith("gate."))

    weights = {k: v for k, v in donor.state_dict().items() if carried(k)}
    result = model.load_state_dict(weights, strict=False)
    missing = [k for k in result.missing_keys if carried(k)]
    if missing or result.unexpected_keys:
        raise CheckpointError(
            f"{source} does not fit this network: {missing or result.unexpected_keys}"
        )


def _to_device(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


@torch.no_grad()
def validate(model: DiffusionPolicy, loader: DataLoader, device: torch.device) -> dict[str, float]:
    """Mean loss and one-step action errors over ``loader``; full-DDIM errors on batch 1."""
    totals = dict.fromkeys(METRICS, 0.0)
    count = 0
    sampled: dict[str, float] = {}
    for i, batch in enumerate(loader):
        batch = _to_device(batch, device)
        _, metrics = model.compute_loss(batch)
        n = len(batch["action"])
        for key in METRICS:
            totals[key] += metrics[key] * n
        count += n
        if i == 0:
            noise = torch.randn(batch["action"].shape, device=device)
            actions = model.sample(batch, noise, fast=True)
            errors = model.action_errors(actions, batch["action"])
            sampled = {f"sample_{k}": v for k, v in errors.items()}
    return {k: v / max(count, 1) for k, v in totals.items()} | sampled


class _MetricsLog:
    """TensorBoard scalars and one CSV row per epoch (appended to on resume)."""

    def __init__(self, out: Path) -> None:
        self.writer = SummaryWriter(str(out / "tb"))
        self.csv_path = out / "metrics.csv"

    def log(self, row: dict[str, Any]) -> None:
        step = int(row["step"])
        for key, value in row.items():
            if key not in ("epoch", "step"):
                self.writer.add_scalar(key, value, step)
        self.writer.flush()
        new = not self.csv_path.exists()
        with self.csv_path.open("a", newline="") as file:
            writer = csv.DictWriter(file, fieldnames=list(row))
            if new:
                writer.writeheader()
            writer.writerow(row)

    def close(self) -> None:
        self.writer.close()


def _train_epoch(
    state: TrainState,
    loader: DataLoader,
    accelerator: Accelerator,
    epoch: int,
    config: PolicyConfig,
    show: bool,
    ckpt_dir: Path,
) -> dict[str, float]:
    """One pass over ``loader``, stepping ``state``; returns the epoch's mean metrics."""
    state.model.train()
    sums = dict.fromkeys(METRICS, 0.0)
    bar = tqdm(loader, desc=f"epoch {epoch + 1}/{config.epochs}", disable=not show, leave=False)
    for batch in bar:
        loss, metrics = state.model(batch)  # forward = compute_loss (DDP syncs through it)
        if not math.isfinite(metrics["loss"]):
            raise TrainingDiverged(
                f"loss is {metrics['loss']} at epoch {epoch + 1}, step {state.step}: training "
                f"stopped; the last good checkpoint is {ckpt_dir / LAST} "
                "(lower lr, check the data for NaNs, then --resume)"
            )
        state.optimizer.zero_grad(set_to_none=True)
        accelerator.backward(loss)
        state.optimizer.step()
        state.scheduler.step()
        state.ema.update(accelerator.unwrap_model(state.model))
        state.step += 1
        for key in METRICS:
            sums[key] += metrics[key]
        bar.set_postfix(loss=f"{metrics['loss']:.4f}")
    return {key: value / max(len(loader), 1) for key, value in sums.items()}


def train(
    config: PolicyConfig,
    data_path: str | Path,
    out_dir: str | Path,
    resume: bool = False,
    progress: bool = True,
    init_from: str | Path | None = None,
) -> Path:
    """Train a policy on the store at ``data_path``; return the path of ``last``.

    ``resume`` continues from ``out_dir/checkpoints/last`` (weights, EMA, optimizer, LR
    schedule, epoch; per-epoch RNG seeds make the continuation deterministic) and may
    only change `RESUMABLE_CHANGES` (e.g. more epochs).
    """
    # A copy: what the run adds (a donor's path, a resumed run's extras) stays out of the
    # caller's config.
    config = replace(config)
    out = Path(out_dir)
    ckpt_dir = out / "checkpoints"
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file; a training run is a directory")
    if not resume and any((out / name).exists() for name in ("checkpoints", "metrics.csv")):
        raise ValueError(
            f"{out} already holds a training run; pass --resume to continue it, or choose "
            "another --out (nothing was changed)"
        )
    if resume and not (ckpt_dir / LAST).is_symlink():
        raise ValueError(f"nothing to resume: {ckpt_dir / LAST} does not exist")
    if init_from is not None and resume:
        raise ValueError("choose one of resume (this run) and init_from (another run)")
    if init_from is not None:  # a mistyped donor fails before the data is read
        read_meta(resolve_checkpoint(init_from))
    # Without a GPU, accelerate treats torchrun's processes as one-process runs unless told
    # it is on the CPU: each would train alone and all would write the same run folder.
    several = int(os.environ.get("WORLD_SIZE", "1")) > 1
    accelerator = Accelerator(cpu=several and not torch.cuda.is_available())
    if several:
        # DDP compares a gradient's strides with its bucket's, including those of size-1
        # dimensions: 1x1 convolution kernels trip it though their memory layout is the
        # same, so the warning is a false alarm (PyTorch reducer.cpp) that only scares users.
        # Only gradients with a size-1 dimension are silenced; any other mismatch still shows.
        warnings.filterwarnings("ignore", message=DDP_SIZE_ONE_STRIDE_WARNING)
    device = accelerator.device
    validate_store(data_path, require_episodes=True)  # e.g. deleted chunks read back as zeros
    fingerprint = data_fingerprint(data_path, config)
    show = progress and accelerator.is_main_process
    train_set = PolicyDataset(data_path, config, "train", progress=show)
    val_set = PolicyDataset(data_path, config, "val", progress=show)
    if len(train_set) == 0:
        raise ValueError(f"{data_path} has no training windows for horizon {config.horizon}")

    model = DiffusionPolicy(config)
    lowdim = training_lowdim(data_path, config)
    model.pose_normalizer.fit(lowdim["pose"])
    model.action_normalizer.fit(lowdim["action"])
    if model.state_normalizer is not None:
        model.state_normalizer.fit(lowdim[FRUIT_STATE_KEY])
    last = None
    if init_from is not None:
        _warm_start(model, init_from)
        config.extra = {**config.extra, "init_from": str(Path(init_from).resolve())}
    if resume:
        last = last_checkpoint(ckpt_dir)
        meta = read_meta(last)
        saved = PolicyConfig.load(last / "config.json")
        _check_resumable(saved, config)
        config.extra = {**saved.extra, **config.extra}  # keep e.g. init_from on resume
        if meta["fingerprint"]["schema_hash"] != fingerprint["schema_hash"]:
            raise CheckpointError(f"cannot resume: {data_path} has another layout than the run's")
        model.load_state_dict(load_file(last / "model.safetensors"))
    ema = EMA(model, config)

    optimizer = torch.optim.AdamW(
        model.parameters(),
        lr=config.lr,
        betas=config.betas,
        weight_decay=config.weight_decay,
        # One fused kernel for all parameters: updating the cpu profile's ~100 small
        # tensors one at a time took 20 of its ~200 ms per step, fused 6 ms.
        fused=device.type in ("cpu", "cuda"),
    )
    train_loader, val_loader = _loader(train_set, config, True), _loader(val_set, config, False)
    shuffle_generator = train_loader.generator
    model, optimizer, train_loader = accelerator.prepare(model, optimizer, train_loader)
    if len(train_loader) == 0:
        raise ValueError(
            f"{data_path} has {len(train_set)} training windows: not one full batch of "
            f"{config.batch_size} for each of {accelerator.num_processes} processes "
            "(lower --batch-size or record more episodes)"
        )
    ema.model.to(device)
    total_steps = config.epochs * len(train_loader)
    scheduler = get_cosine_schedule_with_warmup(optimizer, config.warmup_steps, total_steps)
    state = TrainState(model, ema, optimizer, scheduler)
    if last is not None:
        state.restore(last)
    log = _MetricsLog(out) if accelerator.is_main_process else None
    if accelerator.is_main_process:
        out.mkdir(parents=True, exist_ok=True)
        config.save(out / "config.json")
    previous: Path | None = None
    try:
        for epoch in range(state.epoch, config.epochs):
            # Per-epoch seeds: a resumed run draws the same noise and batches as an unbroken one.
            torch.manual_seed(config.seed + 1009 * epoch + accelerator.process_index)
            shuffle_generator.manual_seed(config.seed + epoch)
            started = time.perf_counter()
            means = _train_epoch(state, train_loader, accelerator, epoch, config, show, ckpt_dir)
            state.epoch = epoch + 1
            row: dict[str, Any] = {"epoch": epoch + 1, "step": state.step}
            row |= {f"train/{k}": v for k, v in means.items()}
            row["lr"] = state.scheduler.get_last_lr()[0]
            row["epoch_seconds"] = time.perf_counter() - started
            if accelerator.is_main_process:
                if len(val_set) and (epoch + 1) % config.val_every == 0:
                    val = validate(state.ema.model, val_loader, device)
                    row |= {f"val/{k}": v for k, v in val.items()}
                log.log(row)
                periodic = (epoch + 1) % config.checkpoint_every == 0
                path = save_checkpoint(
                    ckpt_dir,
                    f"epoch_{epoch + 1:04d}",
                    accelerator.unwrap_model(state.model),
                    state.ema.model,
                    fingerprint,
                    meta={"epoch": epoch, "step": state.step, "metrics": row},
                    train_state=state.resumable(),
                )
                if previous is not None:
                    shutil.rmtree(previous, ignore_errors=True)
                previous = None if periodic else path
            accelerator.wait_for_everyone()
    finally:
        if log is not None:
            log.close()
    return ckpt_dir / LAST


def run_from_args(args: argparse.Namespace) -> int:
    """Build the config from parsed `add_arguments` options and train."""
    config = make_config(args.profile, **overrides_from_args(args))
    last = train(
        config,
        args.data,
        args.out,
        resume=args.resume,
        progress=not args.no_progress,
        init_from=args.init_from,
    )
    if PartialState().is_main_process:  # one line, also under torchrun / accelerate launch
        print(f"last checkpoint: {last.resolve()}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run_from_args(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
