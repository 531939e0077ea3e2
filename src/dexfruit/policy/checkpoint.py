"""Checkpoint directories: safetensors weights, the full config, normalizer stats, fingerprint.

Layout of one checkpoint directory::

    model.safetensors   training weights          ema.safetensors   EMA weights (inference)
    config.json         the full PolicyConfig     normalizer.json   pose/action min/max
    meta.json           variant, epoch, step, data fingerprint
    train_state.pt      optimizer, LR schedule, RNG (only what `--resume` needs)

Every checkpoint is written to a staging directory and renamed into place; ``last`` is a
symlink swapped atomically with `os.replace`, so it always names a complete checkpoint
(`last_checkpoint` reads it). A checkpoint written again under its old name (an epoch
re-run) is staged, ``last`` moved to the staged copy, and only then is the old one removed.

`export_policy` writes the inference part alone (EMA weights, config, normaliser, meta
with the data fingerprint): what ships in ``models/<fruit>/<variant>/``.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from dexfruit.policy.config import PolicyConfig
from dexfruit.policy.model import DiffusionPolicy

LAST = "last"


class CheckpointError(ValueError):
    """A checkpoint is missing, incomplete, or does not fit the requested use."""


def _state(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().contiguous().cpu() for k, v in module.state_dict().items()}


def save_checkpoint(
    directory: str | Path,
    name: str,
    model: DiffusionPolicy,
    ema: DiffusionPolicy | None,
    fingerprint: dict[str, Any],
    meta: dict[str, Any] | None = None,
    train_state: dict[str, Any] | None = None,
) -> Path:
    """Write checkpoint ``directory/name`` atomically and point ``directory/last`` at it."""
    root = Path(directory)
    root.mkdir(parents=True, exist_ok=True)
    final = root / name
    tmp = root / f".{name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    save_file(_state(model), tmp / "model.safetensors")
    if ema is not None:
        save_file(_state(ema), tmp / "ema.safetensors")
    model.config.save(tmp / "config.json")
    normalizer = {
        "pose": model.pose_normalizer.stats(),
        "action": model.action_normalizer.stats(),
        **({"state": model.state_normalizer.stats()} if model.state_normalizer is not None else {}),
    }
    (tmp / "normalizer.json").write_text(json.dumps(normalizer, indent=2) + "\n")
    record = {"variant": model.config.variant, "fingerprint": fingerprint, **(meta or {})}
    (tmp / "meta.json").write_text(json.dumps(record, indent=2) + "\n")
    if train_state is not None:
        torch.save(train_state, tmp / "train_state.pt")
    if final.exists():
        _point_last(root, tmp.name)  # `last` may name `final`: keep it on a complete copy
        shutil.rmtree(final)
    os.replace(tmp, final)
    _point_last(root, name)
    return final


def _point_last(root: Path, name: str) -> None:
    link = root / f".{LAST}.tmp-{os.getpid()}"
    link.unlink(missing_ok=True)
    link.symlink_to(name)
    os.replace(link, root / LAST)


def last_checkpoint(directory: str | Path) -> Path:
    """The checkpoint ``directory/last`` names, resolved.

    A kill between renaming a re-written checkpoint's staging directory into place and
    moving ``last`` back to it leaves ``last`` naming the staging directory, which by then
    is the checkpoint under its own name: that one is returned.
    """
    link = Path(directory) / LAST
    target = link.resolve()
    staged = target.name.startswith(".") and ".tmp-" in target.name
    if not target.exists() and staged:
        target = target.with_name(target.name[1:].rpartition(".tmp-")[0])
    if not target.exists():
        raise CheckpointError(f"{link} names no checkpoint ({target} is missing)")
    return target


def read_meta(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    weights = any((path / f"{w}.safetensors").is_file() for w in ("model", "ema"))
    if not (path / "meta.json").is_file() or not weights:
        raise CheckpointError(f"{path} is not a complete policy checkpoint")
    return json.loads((path / "meta.json").read_text())


INFERENCE_FILES = ("ema.safetensors", "config.json", "normalizer.json", "meta.json")
"""What a policy needs to run: `export_policy` copies these and nothing else."""


def export_policy(source: str | Path, out: str | Path, half: bool = False) -> Path:
    """Copy a checkpoint's inference files (EMA weights, no optimiser) to ``out`` atomically.

    ``half`` stores the floating-point weights as float16: half the size of a shipped model
    in git, and `load_model` casts them back to float32 (`load_state_dict` copies into the
    float32 network), so only the rounding of the weights changes; measure a half model
    itself, not the run it came from.

    ``source`` may be a run directory (its last checkpoint); ``meta.json`` records which
    checkpoint it was. An existing ``out`` is replaced only once the new copy is complete;
    other files in it (a model card) are kept. An ``out`` that is a file or a link, or
    holds a training run or a zarr store, is refused: the copy would replace it, turning
    e.g. a run's ``checkpoints/last`` link into a directory that ``--resume`` cannot use.
    """
    source = resolve_checkpoint(source)
    record = read_meta(source)
    if not (source / "ema.safetensors").is_file():
        raise CheckpointError(f"{source} has no EMA weights to export")
    out = Path(out)
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise ValueError(f"{out} is a file or a link; export into a folder (nothing was changed)")
    for marker, what in (("checkpoints", "a training run"), ("zarr.json", "a zarr store")):
        if (out / marker).exists():
            raise ValueError(
                f"{out} holds {what}; export into a folder of its own (nothing was changed)"
            )
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    if out.is_dir():
        shutil.copytree(out, tmp)  # keeps the model card and anything else beside the files
    else:
        tmp.mkdir()
    for name in INFERENCE_FILES[1:-1]:
        shutil.copy2(source / name, tmp / name)
    if half:
        state = load_file(source / "ema.safetensors")
        save_file(
            {k: v.half() if v.is_floating_point() else v for k, v in state.items()},
            tmp / "ema.safetensors",
        )
    else:
        shutil.copy2(source / "ema.safetensors", tmp / "ema.safetensors")
    record = {
        **record,
        "exported_from": str(source),
        "weights_dtype": "float16" if half else "float32",
    }
    (tmp / "meta.json").write_text(json.dumps(record, indent=2) + "\n")
    old = out.parent / f".{out.name}.old-{os.getpid()}"
    if out.exists():
        os.replace(out, old)
    os.replace(tmp, out)
    shutil.rmtree(old, ignore_errors=True)
    return out


def resolve_checkpoint(path: str | Path) -> Path:
    """A checkpoint directory itself, or a training run's ``checkpoints/last``."""
    path = Path(path)
    last = path / "checkpoints" / LAST
    if not (path / "meta.json").is_file() and last.is_symlink():
        return last_checkpoint(last.parent)
    return path


def load_model(
    path: str | Path, variant: str | None = None, weights: str = "ema"
) -> tuple[DiffusionPolicy, dict[str, Any]]:
    """Build the model from ``config.json`` and load ``weights`` ("ema" or "model").

    `path` may be a run directory (its last checkpoint is used). Refuses a checkpoint of
    another variant than ``variant`` (when given).
    """
    path = resolve_checkpoint(path)
    meta = read_meta(path)
    config = PolicyConfig.load(path / "config.json")
    if variant is not None and config.variant != variant:
        raise CheckpointError(
            f"{path} holds a {config.variant!r} policy, not the requested {variant!r}"
        )
    model = DiffusionPolicy(config)
    file = path / f"{weights}.safetensors"
    if weights == "ema" and not file.is_file():
        file = path / "model.safetensors"
    try:
        state = load_file(file)
    except (OSError, SafetensorError) as err:
        raise CheckpointError(f"{file} cannot be read ({err}); the checkpoint is damaged") from err
    try:
        model.load_state_dict(state)
    except RuntimeError as err:  # names or shapes differ from what config.json builds
        first = str(err).splitlines()[1].strip() if "\n" in str(err) else str(err)
        raise CheckpointError(
            f"{file} does not fit the network {path / 'config.json'} describes ({first})"
        ) from err
    return model, meta


def load_train_state(path: str | Path) -> dict[str, Any]:
    file = Path(path) / "train_state.pt"
    if not file.is_file():
        raise CheckpointError(f"{path} has no train_state.pt; it cannot be resumed")
    return torch.load(file, weights_only=True)


def check_fingerprint(fingerprint: dict[str, Any], keys: dict[str, dict[str, Any]]) -> None:
    """Fail clearly when observation/data ``keys`` ({key: {dtype, shape}}) differ from training."""
    expected = fingerprint["keys"]
    problems = []
    for key, spec in expected.items():
        if key == "action":
            continue
        if key not in keys:
            problems.append(f"{key}: missing")
        elif list(keys[key]["shape"]) != list(spec["shape"]) or keys[key]["dtype"] != spec["dtype"]:
            problems.append(f"{key}: {keys[key]} but trained on {spec}")
    if problems:
        raise CheckpointError(
            "observations do not match the data the policy was trained on "
            f"({fingerprint['store_path']}): " + "; ".join(problems)
        )
