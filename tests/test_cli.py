"""The command-line contract: names, keys and error messages users rely on."""

import argparse
import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from dexfruit.cli import build_parser, main
from dexfruit.console import DEBUG_ENV, run_command
from dexfruit.sim.densetact import DenseTactConfig, DenseTactSensor, sphere_indentation


def test_rollout_prints_the_contract_keys(capsys):
    code = main(
        [
            "rollout",
            "--controller",
            "scripted",
            "--fruit",
            "tomato",
            "--size",
            "small",
            "--episodes",
            "1",
            "--seed",
            "2",
            "--image-size",
            "32",
            "--tactile-size",
            "48",
            "--json",
            "--no-progress",
        ]
    )
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    for key in ("success_rate", "drop_rate", "bruise_pct", "stiffness_pct", "steps_per_second"):
        assert key in report
    assert report["success_rate"] == 1.0


def test_rollout_writes_a_video(tmp_path):
    video = tmp_path / "ep.gif"
    code = main(
        [
            "rollout",
            "--fruit",
            "blackberry",
            "--size",
            "medium",
            "--episodes",
            "1",
            "--image-size",
            "32",
            "--tactile-size",
            "32",
            "--video",
            str(video),
            "--no-progress",
        ]
    )
    assert code == 0 and video.stat().st_size > 10_000


def _write_sensor_images(tmp_path, depth_mm, size=160):
    sensor = DenseTactSensor(DenseTactConfig(resolution=size), rng=0)
    ref = sensor.reference_frame()
    press = sphere_indentation(
        sensor.geometry, np.array([0, 0, 0.0125 + 0.015 - depth_mm / 1e3]), 0.015
    )
    Image.fromarray(ref).save(tmp_path / "ref.png")
    Image.fromarray(sensor.frame(press)).save(tmp_path / "frame.png")


@pytest.mark.parametrize("depth_mm,contact", [(0.0, False), (0.3, True)])
def test_tactile_energy_detects_contact_on_image_files(tmp_path, depth_mm, contact):
    _write_sensor_images(tmp_path, depth_mm)
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "dexfruit.cli",
            "tactile",
            "energy",
            "--reference",
            str(tmp_path / "ref.png"),
            str(tmp_path / "frame.png"),
            "--json",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    result = json.loads(out.stdout)
    assert result["contact"] is contact and result["tau"] == 500.0


def test_16_bit_grey_sensor_frames_keep_their_contact(tmp_path, capsys):
    """A machine-vision camera's 16-bit grey frames: a press must read as contact, as the
    same frames in 8 bits do (converting 16-bit values directly saturates them at 255)."""
    rng = np.random.default_rng(0)
    reference = rng.integers(20000, 30000, (96, 96)).astype(np.uint16)
    pressed = reference.copy()
    pressed[30:60, 30:60] += 8000
    for name, image in (("ref", reference), ("press", pressed)):
        Image.fromarray(image).save(tmp_path / f"{name}16.png")
        Image.fromarray(np.round(image / 257).astype(np.uint8)).save(tmp_path / f"{name}8.png")
    energies = []
    for bits in (16, 8):
        argv = ["tactile", "energy", "--reference", str(tmp_path / f"ref{bits}.png")]
        assert main([*argv, str(tmp_path / f"press{bits}.png"), "--json"]) == 0
        energies.append(json.loads(capsys.readouterr().out))
    assert energies[0]["contact"] and energies[0]["energy"] == energies[1]["energy"]


def test_a_bug_says_it_is_one(capsys, monkeypatch) -> None:
    """An error the code did not raise on purpose is named a bug (bad input is a plain
    message: tests/test_bad_input.py); DEXFRUIT_DEBUG shows the traceback instead."""
    monkeypatch.delenv(DEBUG_ENV, raising=False)

    def broken(args):
        raise KeyError("oops")

    assert run_command(broken, argparse.Namespace(), "dexfruit") == 2
    assert "unexpected KeyError" in capsys.readouterr().err
    monkeypatch.setenv(DEBUG_ENV, "1")
    with pytest.raises(KeyError):
        run_command(broken, argparse.Namespace(), "dexfruit")


@pytest.mark.parametrize(
    ("command", "config", "renamed"),
    [
        ("rollout", "dexfruit.evaluation.config:RolloutConfig", {}),
        ("collect", "dexfruit.sim.config:CollectConfig", {}),
        # scan's --size is the fruit's size class, not a ScanConfig field
        ("scan", "dexfruit.sim.config:ScanConfig", {"size": ""}),
        # evaluate's options set its protocol and the rollouts it runs; its first seed is
        # the protocol's held-out seed (test_evaluate.py), not a rollout's
        (
            "evaluate",
            "dexfruit.evaluation.config:EvaluateConfig dexfruit.evaluation.config:RolloutConfig",
            {"seed": ""},
        ),
    ],
)
def test_command_defaults_are_the_config_defaults(
    command: str, config: str, renamed: dict[str, str]
) -> None:
    """An option named like a config field defaults to that field (or to None, which
    leaves the field's default): one home per default, so the two cannot drift."""
    import argparse
    import dataclasses
    import importlib

    defaults = {}
    for path in config.split():
        module, name = path.split(":")
        cls = getattr(importlib.import_module(module), name)
        defaults |= {f.name: f.default for f in dataclasses.fields(cls)}
    subparsers = next(
        a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)
    )
    checked = 0
    for action in subparsers.choices[command]._actions:
        field = renamed.get(action.dest, action.dest)
        if field in defaults and action.default is not None:
            assert action.default == defaults[field], action.dest
            checked += 1
    assert checked >= 2


def _command_parsers(parser, path=()):
    """Every (sub)command's parser with its path, e.g. ("data", "view")."""
    import argparse

    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                yield from _command_parsers(child, (*path, name))


def test_every_help_page_renders_its_percent_signs() -> None:
    """argparse %-formats option help but prints a description as written, so a '%%' that
    option help needs shows doubled in a description."""
    pages = dict(_command_parsers(build_parser()))
    assert len(pages) > 15 and ("data", "view") in pages
    for path, parser in pages.items():
        page = parser.format_help()
        assert "usage: dexfruit" in page, path
        assert "%%" not in page, f"dexfruit {' '.join(path)} --help shows '%%'"
