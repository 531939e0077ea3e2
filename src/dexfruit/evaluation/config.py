"""What an evaluation runs: one rollout (`RolloutConfig`) and the paper's protocol over
them (`EvaluateConfig`).

Kept apart from the code that runs them, which loads MuJoCo and torch, so `dexfruit --help`
builds its options from these fields and docstrings (`dexfruit.options`).
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class RolloutConfig:
    """Episodes of one controller or trained policy on one fruit kind and size class."""

    controller: str = "scripted"
    """scripted: close until tactile contact, squeeze just enough; scripted-fixed: close to
    one average-fruit width; expert: the scripted grasp with a person's variability, the
    demonstrator of `dexfruit collect` (the paper's teleoperated reference)."""
    fruit: str = "strawberry"
    """Fruit kind of the catalogue."""
    size: str = "medium"
    """Size class (tomatoes have only small and medium)."""
    episodes: int = 10
    """Episodes to run; episode k uses seed + k."""
    seed: int = 0
    """Seed of the first episode (fruit instance, start pose, policy sampling noise)."""
    same_fruit: bool = False
    """Regrasp one fruit instance in every episode, carrying its damage (the paper's
    protocol)."""
    image_size: int = 96
    """`WorldConfig.image_size`."""
    tactile_size: int = 96
    """`WorldConfig.tactile_size`."""
    max_steps: int = 200
    """Step limit per episode (10 Hz)."""
    start_spread: float = 0.0
    """`WorldConfig.start_spread`."""
    tactile_config: str | None = None
    """`WorldConfig.tactile_config`."""
    checkpoint: str | None = None
    """Run a trained policy (a `dexfruit train` run directory, a checkpoint or a shipped
    model such as models/strawberry/dexfruit) instead of a scripted controller."""
    latency_steps: int = 0
    """With a checkpoint: actions dropped at the start of each predicted chunk (the paper's
    execution-latency rule)."""
    action_steps: int | None = None
    """With a checkpoint: actions of each predicted chunk executed before the next
    prediction (default: the policy's own `n_action_steps`, as trained)."""
    samples: int = 1
    """With a checkpoint: action chunks drawn per prediction; their element-wise median is
    executed (robust to single draws that stray)."""
    device: str = "cpu"
    """With a checkpoint: the torch device the policy runs on, e.g. cuda or cuda:1; the
    simulator stays on the CPU."""


PAPER_TRIALS = {"strawberry": 25, "tomato": 50, "blackberry": 20}
"""Grasps of the same fruit per method and size class in the paper's Table I."""
PAPER_STIFFNESS = {"strawberry": True, "tomato": True, "blackberry": False}
"""Whether the paper reports % stiffness for the kind (not for blackberries)."""
HELD_OUT_SEED = 1000
"""First trial seed by default: no shipped policy's demonstrations used seeds 1000-1999."""


@dataclass(frozen=True)
class EvaluateConfig:
    """What one evaluation measures; saved beside its records as ``config.json``."""

    rollout: RolloutConfig = field(default_factory=lambda: RolloutConfig(seed=HELD_OUT_SEED))
    """The method (controller or checkpoint), fruit kind, world and first seed; the protocol
    sets size, seed, episodes and same_fruit per unit."""
    sizes: tuple[str, ...] = ()
    """Size classes to evaluate; () = all of the kind's."""
    fresh: int = 24
    """Independent fresh-fruit trials per size class, for the success rate (seeds seed,
    seed + 1, ...)."""
    trials: int | None = None
    """Grasps of the same fruit per size class, for bruise and stiffness (its seed: seed +
    fresh); None = the paper's 25 per strawberry, 50 per tomato, 20 per blackberry; 0
    skips them."""
    stiffness: bool | None = None
    """Report % stiffness kept; None = as the paper does (not for blackberries)."""

    def __post_init__(self) -> None:
        from dexfruit.sim.catalogue import load_catalogue  # reads the TOML; not at import

        kinds = load_catalogue().fruits
        fruit = self.rollout.fruit
        if fruit not in kinds:
            raise ValueError(f"unknown fruit {fruit!r}; choose from {sorted(kinds)}")
        sizes = tuple(self.sizes) or tuple(kinds[fruit].sizes)
        unknown = [s for s in sizes if s not in kinds[fruit].sizes]
        if unknown:
            raise ValueError(
                f"{fruit} has no size {unknown[0]!r}; its sizes are {list(kinds[fruit].sizes)}"
            )
        object.__setattr__(self, "sizes", sizes)
        if self.trials is None:
            if fruit not in PAPER_TRIALS:
                raise ValueError(f"the paper has no regrasp count for {fruit}; give trials")
            object.__setattr__(self, "trials", PAPER_TRIALS[fruit])
        if self.stiffness is None:
            object.__setattr__(self, "stiffness", PAPER_STIFFNESS.get(fruit, True))
        if self.fresh < 0 or self.trials < 0 or self.fresh + self.trials == 0:
            raise ValueError(
                f"need fresh >= 0 and trials >= 0, not both 0 (got {self.fresh}, {self.trials})"
            )

    @property
    def method(self) -> str:
        return self.rollout.checkpoint or self.rollout.controller
