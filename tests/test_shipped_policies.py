"""The policies that ship in models/ still do the task in today's simulator.

A change to the world, the tactile synthesis or the preprocessing that breaks trained
policies fails here, not in a user's evaluation. Seeds are held-out ones (the demos used
100-179 and 2000-2099); the bar is below the measured single-draw rate (the model card) so
that float rounding on another CPU does not flip the verdict, but far above a broken policy
(which picks none).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from dexfruit.evaluation.rollout import RolloutConfig, run_rollouts
from dexfruit.policy import Policy

MODELS = Path(__file__).resolve().parents[1] / "models"
STRAWBERRY = MODELS / "strawberry" / "dexfruit"


@pytest.fixture(autouse=True)
def _threads() -> None:
    torch.set_num_threads(2)


def test_the_shipped_policy_loads_with_its_card_and_fingerprint() -> None:
    policy = Policy.load(STRAWBERRY, variant="dexfruit")
    assert policy.config.profile == "cpu" and policy.fingerprint is not None
    meta = json.loads((STRAWBERRY / "meta.json").read_text())
    assert meta["fingerprint"]["n_episodes"] > 0
    assert "Measured" in (STRAWBERRY / "README.md").read_text()


@pytest.mark.parametrize("size", ["small", "large"])
def test_the_shipped_strawberry_policy_picks_and_places_with_one_draw(size: str) -> None:
    config = RolloutConfig(
        fruit="strawberry",
        size=size,
        episodes=3,
        seed=1000,
        checkpoint=str(STRAWBERRY),
        samples=1,
    )
    report = run_rollouts(config, progress=False)
    assert report["success_rate"] >= 2 / 3, report["episodes"]
    assert report["bruise_pct"] < 5.0
