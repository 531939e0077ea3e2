"""`dexfruit evaluate`: the paper's protocol, its records, resuming and parallel trials."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dexfruit.cli import build_parser, main
from dexfruit.evaluation.config import HELD_OUT_SEED, EvaluateConfig, RolloutConfig
from dexfruit.evaluation.protocol import plan
from dexfruit.evaluation.rollout import run_rollouts

SMALL = ["--image-size", "32", "--tactile-size", "32", "--no-progress"]


def _evaluate(out: Path, *extra: str) -> list[str]:
    return [
        "evaluate",
        "--controller",
        "expert",
        "--fruit",
        "strawberry",
        "--sizes",
        "medium",
        "--fresh",
        "5",
        "--trials",
        "2",
        "--seed",
        "11",
        "--out",
        str(out),
        *SMALL,
        *extra,
    ]


def test_the_protocol_defaults_follow_the_paper() -> None:
    berry = EvaluateConfig(rollout=RolloutConfig(fruit="blackberry"))
    assert (berry.trials, berry.stiffness, berry.sizes) == (20, False, ("small", "medium", "large"))
    tomato = EvaluateConfig(rollout=RolloutConfig(fruit="tomato"), trials=3, stiffness=False)
    assert (tomato.trials, tomato.stiffness, tomato.sizes) == (3, False, ("small", "medium"))
    with pytest.raises(ValueError, match="no size 'large'"):
        EvaluateConfig(rollout=RolloutConfig(fruit="tomato"), sizes=("large",))
    with pytest.raises(ValueError, match="not both 0"):
        EvaluateConfig(fresh=0, trials=0)
    assert EvaluateConfig().rollout.seed == HELD_OUT_SEED  # seeds no shipped demo used
    args = ["evaluate", "--controller", "expert", "--fruit", "tomato", "--out", "x"]
    assert build_parser().parse_args(args).seed == HELD_OUT_SEED
    # Fresh trials take seeds K, K+1, ... in units of a few; the regrasp fruit comes after.
    units = plan(EvaluateConfig(rollout=RolloutConfig(seed=7), sizes=("small",), fresh=6))
    assert [(u.kind, u.seed, u.episodes) for u in units] == [
        ("fresh", 7, 4),
        ("fresh", 11, 2),
        ("regrasp", 13, 25),
    ]


def test_n_episodes_from_one_seed_are_n_one_episode_runs() -> None:
    # What lets the protocol share trials out: an episode depends on its own seed only
    # (the expert draws its speed from the episode's stream).
    config = RolloutConfig(controller="expert", episodes=2, seed=21, image_size=32, tactile_size=32)
    together = run_rollouts(config, progress=False)["episodes"]
    apart = [
        run_rollouts(RolloutConfig(**{**vars(config), "episodes": 1, "seed": s}), progress=False)
        for s in (21, 22)
    ]
    for joint, alone in zip(together, apart, strict=True):
        assert {**joint, "episode": 0} == alone["episodes"][0]


def test_evaluate_writes_records_and_summary_and_resumes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "eval"
    assert main(_evaluate(out, "--json")) == 0
    summary = json.loads(capsys.readouterr().out)
    assert {"success_rate", "bruise_pct", "stiffness_pct", "trials"} <= set(summary)
    assert summary["trials"] == 2 and summary["attempts"] == 5 and summary["complete"]
    assert summary["success_rate"] == 1.0  # the expert picks every fresh fruit
    medium = summary["sizes"]["medium"]
    assert medium["regrasp"]["attempts"] == 2 and 0 < medium["regrasp"]["stiffness_pct"] <= 100
    lines = (out / "records.jsonl").read_text().splitlines()
    records = [json.loads(line) for line in lines]
    assert [(r["kind"], r["seed"]) for r in records] == [
        *(("fresh", s) for s in range(11, 16)),
        ("regrasp", 16),
        ("regrasp", 16),
    ]
    # The regrasps handle one fruit instance, whose damage carries over (never heals).
    first, second = (r for r in records if r["kind"] == "regrasp")
    assert first["fruit"] == second["fruit"] != records[0]["fruit"]
    assert second["stiffness_pct"] <= first["stiffness_pct"]
    assert second["bruise_pct"] >= first["bruise_pct"]
    assert json.loads((out / "summary.json").read_text()) == summary
    assert json.loads((out / "config.json").read_text())["fresh"] == 5

    # Killed while writing the regrasp series (one of its two records whole, the next torn):
    # the resumed run keeps the finished units as they are (the marker stays), cuts the
    # short one off and runs it again in full.
    finished = [json.loads(line) | {"marker": True} for line in lines[:5]]
    (out / "records.jsonl").write_text(
        "".join(json.dumps(r) + "\n" for r in finished) + lines[5] + "\n" + lines[6][:20]
    )
    (out / "summary.json").unlink()
    assert main(_evaluate(out, "--json")) == 0
    assert json.loads(capsys.readouterr().out)["sizes"] == summary["sizes"]
    resumed = [json.loads(line) for line in (out / "records.jsonl").read_text().splitlines()]
    assert resumed[:5] == finished
    assert [{k: v for k, v in r.items() if k != "marker"} for r in resumed] == records

    # Another protocol into the same folder is refused, and nothing there changes.
    before = (out / "records.jsonl").read_bytes()
    assert main(_evaluate(out, "--fresh", "3")) == 2
    assert "its config differs" in capsys.readouterr().err
    assert (out / "records.jsonl").read_bytes() == before


def test_parallel_trials_write_what_one_process_writes(tmp_path: Path) -> None:
    serial, parallel = tmp_path / "serial", tmp_path / "parallel"
    few = ("--fresh", "1", "--trials", "1")  # two units, one fresh fruit and one series
    assert main(_evaluate(serial, *few)) == 0
    assert main(_evaluate(parallel, *few, "--jobs", "2")) == 0
    assert (parallel / "records.jsonl").read_text() == (serial / "records.jsonl").read_text()
