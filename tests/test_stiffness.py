"""`dexfruit stiffness`: % stiffness from probe recordings, a rig's or the simulator's."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dexfruit.cli import main
from dexfruit.sim.probe import PROBE_CSV_COLUMNS, ProbeResult, read_probe_csv, write_probe_csv


def _rig_csv(path, ks, depths=(0.25, 0.5, 0.75, 1.0, 1.25), noise=0.0, seed=0):
    """A rig's recording: force read as the indenter goes in, at each of four points."""
    rng = np.random.default_rng(seed)
    lines = [",".join(PROBE_CSV_COLUMNS)]
    for point, k in enumerate(ks):
        for d in depths:
            lines.append(f"{point},{90 * point},{d},{k * d + rng.normal(0, noise)}")
    path.write_text("\n".join(lines) + "\n")
    return path


def test_the_paper_percentage_from_two_rig_recordings(tmp_path, capsys) -> None:
    before = _rig_csv(tmp_path / "before.csv", [0.8, 0.9, 1.0, 1.1], noise=0.002, seed=1)
    after = _rig_csv(tmp_path / "after.csv", [0.6, 0.9, 1.0, 1.1], noise=0.002, seed=2)
    assert main(["stiffness", str(before), str(after), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(result["k_before_n_per_mm"], [0.8, 0.9, 1.0, 1.1], atol=0.01)
    assert result["stiffness_pct"] == pytest.approx(100 * 3.6 / 3.8, abs=0.5)


@settings(max_examples=15, deadline=None)
@given(st.lists(st.floats(0.05, 5.0), min_size=1, max_size=6))
def test_the_simulators_probe_reads_back_as_it_was_written(tmp_path_factory, ks) -> None:
    path = tmp_path_factory.mktemp("probe") / "probe.csv"
    result = ProbeResult(
        tuple(90.0 * i for i in range(len(ks))), tuple(k * 1.25 for k in ks), tuple(ks)
    )
    back = read_probe_csv(write_probe_csv(result, path))
    np.testing.assert_allclose(back.spring_constants, ks, rtol=1e-5)
    np.testing.assert_allclose(back.angles_deg, result.angles_deg)


def test_a_rollout_writes_the_probe_before_and_after_its_regrasps(tmp_path, capsys) -> None:
    argv = ["rollout", "--controller", "scripted-fixed", "--fruit", "strawberry", "--size"]
    argv += ["large", "--episodes", "2", "--same-fruit", "--image-size", "32"]
    argv += ["--tactile-size", "32", "--no-progress", "--json", "--probe-csv", str(tmp_path)]
    assert main(argv) == 0
    rollout = json.loads(capsys.readouterr().out)
    assert (
        main(["stiffness", str(tmp_path / "before.csv"), str(tmp_path / "after.csv"), "--json"])
        == 0
    )
    measured = json.loads(capsys.readouterr().out)
    assert measured["stiffness_pct"] == pytest.approx(rollout["stiffness_pct"], abs=0.01)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("point,force_n\n0,1.0\n", "lacks the columns ['displacement_mm']"),
        ("point,displacement_mm,force_n\n0,1.25,x\n", "line 2"),
        ("point,displacement_mm,force_n\n0,0,0.0\n", "no reading past contact"),
        ("point,displacement_mm,force_n\n", "no readings"),
    ],
)
def test_a_bad_recording_is_named_with_its_fault(tmp_path, capsys, text, message) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text(text)
    good = _rig_csv(tmp_path / "good.csv", [1.0])
    assert main(["stiffness", str(good), str(bad)]) != 0
    assert message in capsys.readouterr().err
