"""The policies that ship in models/ still behave as measured in today's simulator.

A change to the world, the tactile synthesis or the preprocessing that breaks trained
policies fails here, not in a user's evaluation. Each fruit's `dexfruit` switch runs 4
medium fruit (seeds 1000-1003), the other variants 2 (seeds 1000-1001; their encoders are
the switch's, so the switch's runs already cover the shared pipeline), on one torch thread
as in their evaluations; the models under models/spread/ in the start-spread world they
were trained for. The bars sit at or just below what each did there (the figures
beside them); a policy broken by such a change lifts none. Their model cards give the full
evaluation.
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
    # fruit/variant: (episodes, lifted bar, placed bar), then what it did there
    "strawberry/dexfruit": (4, 4, 3),  # lifted 4, placed 4 of seeds 1000-1003
    "strawberry/touch": (2, 2, 1),  # lifted 2, placed 2 of seeds 1000-1001
    "strawberry/vision": (2, 2, 1),  # lifted 2, placed 2
    "strawberry/vision_touch": (2, 2, 1),  # lifted 2, placed 2
    "tomato/dexfruit": (4, 4, 3),  # lifted 4, placed 4 of seeds 1000-1003
    "tomato/touch": (2, 2, 1),  # lifted 2, placed 2 of seeds 1000-1001
    "tomato/vision": (2, 2, 1),  # lifted 2, placed 2
    "tomato/vision_touch": (2, 2, 1),  # lifted 2, placed 2
    "blackberry/dexfruit": (4, 4, 3),  # lifted 4, placed 4 of seeds 1000-1003
    "blackberry/touch": (2, 2, 1),  # lifted 2, placed 2 of seeds 1000-1001
    "blackberry/vision": (2, 2, 1),  # lifted 2, placed 2
    "blackberry/vision_touch": (2, 2, 1),  # lifted 2, placed 2
    "spread/strawberry/vision_touch": (2, 2, 1),  # start-spread world: lifted 2, placed 2
    "spread/strawberry/dexfruit": (4, 3, 2),  # start-spread world: lifted 3, placed 3 here
    # (4 and 4 in its evaluation; it places 83 % there, so the bar sits lower)
}
"""Shipped models and their bars on medium fruit from seed 1000."""
SPREAD_WORLD = 0.03
"""`--start-spread` of the models under models/spread/ (their demos' world, their cards)."""


def _world(name: str) -> dict:
    """The fruit kind and start spread a shipped model was trained for."""
    parts = name.split("/")
    return {"fruit": parts[-2], "start_spread": SPREAD_WORLD if parts[0] == "spread" else 0.0}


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
        **_world(name),
        size="medium",
        episodes=SHIPPED[name][0],
        seed=1000,
        checkpoint=str(MODELS / name),
        samples=1,
    )
    report = run_rollouts(config, progress=False)
    lifted = sum(e["lifted"] for e in report["episodes"])
    _, lifted_bar, placed_bar = SHIPPED[name]
    assert lifted >= lifted_bar and report["successes"] >= placed_bar, report["episodes"]
    assert report["failures"]["missed grasp"] == 0
