"""The command-line contract: names, keys and error messages users rely on."""

import argparse
import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from dexfruit.cli import main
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


@pytest.mark.parametrize("name", ["ep.avi", "a_file/ep.gif", "."])
def test_a_bad_video_path_fails_before_any_episode(tmp_path, capsys, monkeypatch, name):
    (tmp_path / "a_file").write_text("not a folder")
    monkeypatch.setattr("dexfruit.evaluation.rollout.PickPlaceEnv", None)  # never reached
    assert main(["rollout", "--episodes", "1", "--video", str(tmp_path / name)]) == 2
    err = capsys.readouterr().err
    assert "video" in err and str(tmp_path / name) in err and "Traceback" not in err


def test_bad_size_is_a_clear_error(capsys):
    code = main(["rollout", "--fruit", "tomato", "--size", "large", "--episodes", "1"])
    assert code == 2
    assert "tomato has no size 'large'" in capsys.readouterr().err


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


def test_tactile_energy_refuses_images_of_different_sizes(tmp_path, capsys):
    Image.fromarray(np.zeros((64, 64, 3), np.uint8)).save(tmp_path / "a.png")
    Image.fromarray(np.zeros((32, 64, 3), np.uint8)).save(tmp_path / "b.png")
    argv = ["tactile", "energy", "--reference", str(tmp_path / "a.png"), str(tmp_path / "b.png")]
    assert main(argv) == 2
    assert "same sensor at the same resolution" in capsys.readouterr().err
    (tmp_path / "bad.png").write_bytes(b"not a png")
    argv = ["tactile", "energy", "--reference", str(tmp_path / "bad.png"), str(tmp_path / "a.png")]
    assert main(argv) == 2
    assert "cannot read image" in capsys.readouterr().err
    Image.fromarray(np.zeros((1, 1, 3), np.uint8)).save(tmp_path / "dot.png")
    argv = [
        "tactile",
        "energy",
        "--reference",
        str(tmp_path / "dot.png"),
        str(tmp_path / "dot.png"),
    ]
    assert main(argv) == 2
    assert "too small for a sensor frame" in capsys.readouterr().err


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


def test_errors_reach_the_user_as_one_line(tmp_path, capsys, monkeypatch) -> None:
    """A bad path is a message naming it; a bug says it is one; DEXFRUIT_DEBUG shows the
    traceback instead."""
    monkeypatch.delenv(DEBUG_ENV, raising=False)
    missing = tmp_path / "nowhere.zarr"
    assert main(["data", "merge", str(tmp_path / "m.zarr"), str(missing)]) != 0
    err = capsys.readouterr().err
    assert str(missing) in err and "Traceback" not in err and len(err.strip().splitlines()) == 1

    def broken(args):
        raise KeyError("oops")

    assert run_command(broken, argparse.Namespace(), "dexfruit") == 2
    assert "unexpected KeyError" in capsys.readouterr().err
    monkeypatch.setenv(DEBUG_ENV, "1")
    with pytest.raises(KeyError):
        run_command(broken, argparse.Namespace(), "dexfruit")
