"""The policies that ship in models/ still behave as measured in today's simulator.

A change to the world, the tactile synthesis or the preprocessing that breaks trained
policies fails here, not in a user's evaluation. The shipped strawberry policy picks and
places 67 of 72 held-out strawberries with one draw (its model card); on the 6 medium
fruit of seeds 1000-1005 it lifted 6 and placed 5, so the bars sit just below that, and a
policy broken by such a change lifts none.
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


def test_the_shipped_strawberry_policy_still_lifts_and_places_fruit_with_one_draw() -> None:
    config = RolloutConfig(
        fruit="strawberry",
        size="medium",
        episodes=6,
        seed=1000,
        checkpoint=str(STRAWBERRY),
        samples=1,
    )
    report = run_rollouts(config, progress=False)
    lifted = sum(e["lifted"] for e in report["episodes"])
    assert lifted >= 5 and report["successes"] >= 4, report["episodes"]
    assert report["failures"]["missed grasp"] == 0
