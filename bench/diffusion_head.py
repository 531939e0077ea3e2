"""How precise is the diffusion head on privileged state, next to the plain regressor?

`bench/action_predictability.py` fits an MLP on the `state` variant's inputs and measures
how far the window determines the expert's chunk (wrist RMS error on held-out episodes,
executed steps). This bench trains the policy's own `DiffusionPolicy` (`state` variant,
the cpu profile's U-Net, `compute_loss`, AdamW with cosine warm-up and the EMA of
`dexfruit train`) on the same windows held in RAM, for a fixed number of optimiser steps,
and measures its DDIM chunks the same way: one draw (what a policy runs) and the mean of
``--draws`` draws (how much of the error is spread between draws rather than bias).

    python bench/diffusion_head.py data/sb-early160.zarr --steps 2000 \
        --set prediction_type=sample --set relative_dims=9

``--set FIELD=VALUE`` overrides any `PolicyConfig` field (tuples as comma lists), so one
command compares prediction types, step counts, batch sizes and network widths at equal
optimiser steps without writing checkpoints.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
import typing

import torch
from diffusers.optimization import get_cosine_schedule_with_warmup

from dexfruit.machine import cpu_name
from dexfruit.policy.config import PolicyConfig, make_config
from dexfruit.policy.dataset import PolicyDataset, training_lowdim
from dexfruit.policy.model import DiffusionPolicy
from dexfruit.policy.preprocess import collate
from dexfruit.policy.train import EMA
from dexfruit.privileged import FRUIT_STATE_KEY


def parse_overrides(pairs: list[str]) -> dict[str, typing.Any]:
    """``FIELD=VALUE`` strings -> `PolicyConfig` overrides, typed from the field's default."""
    defaults = PolicyConfig()
    fields = {f.name for f in dataclasses.fields(PolicyConfig)}
    out: dict[str, typing.Any] = {}
    for pair in pairs:
        name, _, text = pair.partition("=")
        if name not in fields:
            raise SystemExit(f"--set: unknown PolicyConfig field {name!r}")
        default = getattr(defaults, name)
        if isinstance(default, tuple):
            kind = type(default[0]) if default else int
            out[name] = tuple(kind(v) for v in text.split(",") if v)
        elif isinstance(default, bool):
            out[name] = text.lower() in ("1", "true", "yes")
        else:
            out[name] = type(default)(text)
    return out


def all_windows(dataset: PolicyDataset) -> dict[str, torch.Tensor]:
    return collate([dataset[i] for i in range(len(dataset))])


def chunk_errors(
    model: DiffusionPolicy, val: dict[str, torch.Tensor], draws: int, seed: int
) -> dict[str, float]:
    """Wrist RMS error (mm) and jaw RMS error over the executed chunk steps."""
    config = model.config
    executed = slice(config.n_obs_steps - 1, config.n_obs_steps - 1 + config.n_action_steps)
    generator = torch.Generator().manual_seed(seed)

    def rms(actions: torch.Tensor) -> tuple[float, float]:
        error = (actions - val["action"])[:, executed]
        wrist = (error[..., :3] ** 2).sum(-1).mean().sqrt().item() * 1e3
        return wrist, (error[..., 9] ** 2).mean().sqrt().item()

    with torch.inference_mode():
        samples = [
            model.sample(val, torch.randn(val["action"].shape, generator=generator))
            for _ in range(draws)
        ]
    singles = [rms(s) for s in samples]
    mean_wrist, mean_jaw = rms(torch.stack(samples).mean(0))
    return {
        "wrist_mm": sum(s[0] for s in singles) / draws,
        "jaw": sum(s[1] for s in singles) / draws,
        "mean_of_draws_wrist_mm": mean_wrist,
        "mean_of_draws_jaw": mean_jaw,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("store", help="episode store recorded with the fruit state")
    parser.add_argument("--steps", type=int, default=2000, help="optimiser steps")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    parser.add_argument("--val-windows", type=int, default=512, help="held-out windows scored")
    parser.add_argument("--draws", type=int, default=4)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    config = make_config("cpu", variant="state", **parse_overrides(args.set))
    train = all_windows(PolicyDataset(args.store, config, "train"))
    val_set = PolicyDataset(args.store, config, "val")
    pick = torch.randperm(len(val_set), generator=torch.Generator().manual_seed(0))
    val = collate([val_set[int(i)] for i in pick[: args.val_windows]])

    torch.manual_seed(args.seed)
    model = DiffusionPolicy(config)
    lowdim = training_lowdim(args.store, config)
    model.pose_normalizer.fit(lowdim["pose"])
    model.action_normalizer.fit(lowdim["action"])
    model.state_normalizer.fit(lowdim[FRUIT_STATE_KEY])
    ema = EMA(model, config)
    optimizer = torch.optim.AdamW(
        model.parameters(),
        lr=config.lr,
        betas=config.betas,
        weight_decay=config.weight_decay,
        fused=True,
    )
    schedule = get_cosine_schedule_with_warmup(optimizer, config.warmup_steps, args.steps)
    n = len(train["action"])
    started = time.perf_counter()
    model.train()
    for _ in range(args.steps):
        rows = torch.randint(0, n, (config.batch_size,))
        loss, _ = model.compute_loss({k: v[rows] for k, v in train.items()})
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        schedule.step()
        ema.update(model)
    seconds = time.perf_counter() - started
    result = {
        "store": args.store,
        "steps": args.steps,
        "train_seconds": round(seconds, 1),
        "overrides": args.set,
        "cpu": cpu_name(),
        **{k: round(v, 4) for k, v in chunk_errors(ema.model, val, args.draws, 1).items()},
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
