"""DexFruit's tactile diffusion policy (paper Section IV-A), without the simulator.

Files by responsibility (LeRobot's convention): `config` (PolicyConfig, profiles),
`preprocess` (the one observation path), `normalizer`, `model` (encoders, FiLM U-Net,
DDIM), `dataset`, `checkpoint`, `train`, `inference` (`Policy.load(path).predict`).
Heavy modules load on first use so that ``import dexfruit.policy`` stays cheap.
"""

from __future__ import annotations

import importlib
from typing import Any

from dexfruit.policy.config import PolicyConfig, cpu_config, make_config, paper_config

_LAZY = {
    "DiffusionPolicy": "dexfruit.policy.model",
    "MinMaxNormalizer": "dexfruit.policy.normalizer",
    "preprocess_frames": "dexfruit.policy.preprocess",
    "Policy": "dexfruit.policy.inference",
    "CheckpointError": "dexfruit.policy.checkpoint",
    "save_checkpoint": "dexfruit.policy.checkpoint",
    "load_model": "dexfruit.policy.checkpoint",
    "train": "dexfruit.policy.train",
    "TrainingDiverged": "dexfruit.policy.train",
}

__all__ = ["PolicyConfig", "cpu_config", "make_config", "paper_config", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
