"""The policies that ship in models/ still behave as measured in today's simulator.

A change to the world, the tactile synthesis or the preprocessing that breaks trained
policies fails here, not in a user's evaluation. The shipped strawberry policies pick and
place 65-70 of 72 held-out strawberries with one draw, the tomato policy 44 of 48 tomatoes
(their model cards); the bars sit at or just below what each did on the 4 medium fruit of
seeds 1000-1003 (one torch thread, as in their evaluations), and a policy broken by such a
change lifts none.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dexfruit.evaluation.config import RolloutConfig
from dexfruit.evaluation.rollout import run_rollouts
from dexfruit.policy import Policy

MODELS = Path(__file__).resolve().parents[1] / "models"


SHIPPED = {
    "strawberry/dexfruit": {"lifted": 4, "placed": 3},  # lifted 4, placed 3 of seeds 1000-1003
    "strawberry/touch": {"lifted": 4, "placed": 3},  # lifted 4, placed 4
    "strawberry/vision": {"lifted": 4, "placed": 3},  # lifted 4, placed 4
    "strawberry/vision_touch": {"lifted": 4, "placed": 3},  # lifted 4, placed 4
    "tomato/dexfruit": {"lifted": 3, "placed": 2},  # lifted 3, placed 3
}
"""Shipped models (fruit/variant) and their bars on the 4 medium fruit of seeds 1000-1003."""


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_the_shipped_policy_loads_with_its_card_and_fingerprint(name: str) -> None:
    path = MODELS / name
    policy = Policy.load(path, variant=path.name)
    assert policy.config.profile == "cpu" and policy.fingerprint is not None
    meta = json.loads((path / "meta.json").read_text())
    assert meta["fingerprint"]["n_episodes"] > 0
    assert "Measured" in (path / "README.md").read_text()


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_the_shipped_policy_still_lifts_and_places_fruit_with_one_draw(name: str) -> None:
    config = RolloutConfig(
        fruit=name.split("/")[0],
        size="medium",
        episodes=4,
        seed=1000,
        checkpoint=str(MODELS / name),
        samples=1,
    )
    report = run_rollouts(config, progress=False)
    lifted = sum(e["lifted"] for e in report["episodes"])
    bars = SHIPPED[name]
    assert lifted >= bars["lifted"] and report["successes"] >= bars["placed"], report["episodes"]
    assert report["failures"]["missed grasp"] == 0
