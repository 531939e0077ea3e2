"""The DenseTact synthesis looks like a real sensor, and can be fitted to another one.

Targets are the real DenseTact 2.0 statistics of `REAL_DENSETACT` with the tolerances of
docs/simulation.md; the calibration is tested on frames rendered from a known config, which
the fit must recover (no real frame ships with the tests).
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from dexfruit.cli import main
from dexfruit.sim import ENV_ID
from dexfruit.sim.densetact import DenseTactConfig, load_config, save_config
from dexfruit.sim.tactile_calibration import calibrate, holding_press, render_pair
from dexfruit.tactile.statistics import (
    REAL_DENSETACT,
    change_statistics,
    frame_statistics,
    inner_disc,
)

REAL, REAL_PRESS = REAL_DENSETACT


@pytest.fixture(scope="module")
def default_pair() -> tuple[np.ndarray, np.ndarray]:
    return render_pair(DenseTactConfig(resolution=256), seed=0)


def test_default_frame_matches_the_real_densetact(default_pair) -> None:
    stats = frame_statistics(default_pair[0])
    np.testing.assert_allclose(stats.mean_rgb, REAL.mean_rgb, atol=15.0)
    assert abs(stats.grey_std - REAL.grey_std) <= 8.0
    assert abs(stats.texture_std - REAL.texture_std) <= 1.5
    assert abs(stats.speckle_half_width - REAL.speckle_half_width) <= 1


def test_holding_press_changes_the_frame_like_the_real_press(default_pair) -> None:
    reference, pressed = default_pair
    change = change_statistics(pressed, reference)
    for ours, real in [
        (change.mean_change, REAL_PRESS.mean_change),
        (change.share_over_10, REAL_PRESS.share_over_10),
        (change.p99_change, REAL_PRESS.p99_change),
    ]:
        assert real / 2 <= ours <= real * 2, change
    assert change.contact_energy > 500.0  # the paper's tau: a holding press is a contact


def test_holding_press_is_at_the_documented_depth() -> None:
    indentation = holding_press(DenseTactConfig(resolution=128))
    assert indentation.max() == pytest.approx(0.3e-3, rel=0.02)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 255), st.integers(0, 255), st.integers(0, 255))
def test_a_flat_frame_has_its_colour_and_no_gradient_or_texture(r: int, g: int, b: int) -> None:
    frame = np.broadcast_to(np.array([r, g, b], np.uint8), (64, 64, 3)).copy()
    stats = frame_statistics(frame)
    np.testing.assert_allclose(stats.mean_rgb, (r, g, b))
    assert stats.grey_std == pytest.approx(0.0, abs=1e-4)
    assert stats.texture_std == pytest.approx(0.0, abs=1e-4)


def test_inner_disc_is_the_documented_share_of_the_image() -> None:
    assert inner_disc(200).mean() == pytest.approx(np.pi * 0.4**2, rel=0.01)


def test_change_statistics_of_a_known_step() -> None:
    reference = np.full((100, 100, 3), 100, np.uint8)
    frame = reference.copy()
    frame[:, 50:] = 120  # half the disc brightened by 20 grey levels
    change = change_statistics(frame, reference)
    assert change.mean_change == pytest.approx(10.0, rel=0.02)
    assert change.share_over_10 == pytest.approx(0.5, abs=0.02)
    assert change.p99_change == pytest.approx(20.0)


def test_statistics_refuse_frames_that_are_not_sensor_images() -> None:
    with pytest.raises(ValueError, match="uint8"):
        frame_statistics(np.zeros((32, 32, 3)))
    with pytest.raises(ValueError, match="square"):
        frame_statistics(np.zeros((32, 40, 3), np.uint8))
    with pytest.raises(ValueError, match="differ"):
        change_statistics(np.zeros((32, 32, 3), np.uint8), np.zeros((40, 40, 3), np.uint8))


def test_calibration_recovers_a_known_sensor() -> None:
    """Frames of a sensor unlike the default (other LED balance, weaker gradient, coarser and
    stronger dots, more noise, a more sensitive gel): the fit starts from the default and
    must come back to that sensor, rendered with another dot pattern than the fit's."""
    default = DenseTactConfig()
    true = replace(
        default,
        resolution=128,
        sensor_variation=0.0,
        light_powers=(0.6, 0.3, 1.0),
        brightness=300.0,
        illumination_gradient=0.4,
        speckle_contrast=0.5,
        speckle_sigma_mm=0.12,
        noise_std=2.0,
        shading_gain=default.shading_gain * 1.5,
        speckle_shift_mm_per_slope=default.speckle_shift_mm_per_slope * 1.5,
    )
    reference, pressed = render_pair(true, seed=5)
    fitted = calibrate(reference, pressed).config
    np.testing.assert_allclose(fitted.light_powers, true.light_powers, atol=0.05)
    for name, rel in [
        ("brightness", 0.1),
        ("illumination_gradient", 0.15),
        ("speckle_contrast", 0.15),
        ("speckle_sigma_mm", 0.25),  # the half-width it is fitted to is whole pixels
        ("noise_std", 0.35),
        ("shading_gain", 0.15),
    ]:
        assert getattr(fitted, name) == pytest.approx(getattr(true, name), rel=rel), name


def test_sensor_config_round_trips_through_its_file(tmp_path: Path) -> None:
    cfg = replace(DenseTactConfig(), light_powers=(0.2, 0.4, 1.0), resolution=128)
    save_config(cfg, tmp_path / "sensor.toml")
    assert load_config(tmp_path / "sensor.toml") == cfg


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("speckle_contrast = 0.3\nspeckel_sigma_mm = 0.1\n", "unknown sensor config keys"),
        ("speckle_contrast = 'high'\n", "speckle_contrast: expected a number"),
        ("light_powers = 1.0\n", "light_powers: expected a list"),
        ("resolution = 64.5\n", "resolution: expected an integer"),
        ("speckle_contrast = 3.0\n", r"speckle_contrast must be in \[0, 1\]"),
        ("speckle_contrast = \n", "not a sensor config"),
    ],
)
def test_bad_sensor_files_are_refused_by_name(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "sensor.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=message) as error:
        load_config(path)
    assert str(path) in str(error.value)


def test_the_env_renders_a_sensor_file(tmp_path: Path) -> None:
    """gym.make(..., tactile_config=FILE) uses the file's appearance at the env's size."""
    greenish = replace(DenseTactConfig(), light_powers=(0.1, 1.0, 0.1))
    save_config(greenish, tmp_path / "sensor.toml")
    env = gym.make(
        ENV_ID, tactile_size=64, image_size=32, tactile_config=str(tmp_path / "sensor.toml")
    )
    obs, _ = env.reset(seed=0)
    env.close()
    red, green, blue = frame_statistics(obs["tactile_left_ref"]).mean_rgb
    assert obs["tactile_left_ref"].shape == (64, 64, 3)
    assert green > 2 * red and green > 2 * blue


def test_the_env_names_a_bad_sensor_file(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="missing.toml"):
        gym.make(ENV_ID, tactile_config=str(tmp_path / "missing.toml"))


def test_render_stats_and_calibrate_commands(tmp_path: Path, capsys) -> None:
    """The three commands chain: rendered frames -> statistics -> a sensor file the
    renderer takes back, whose synthesis has the same statistics."""
    out = tmp_path / "frames"
    assert main(["tactile", "render", "--size", "96", "--seed", "1", "--out", str(out)]) == 0
    reference, pressed = out / "reference.png", out / "pressed.png"
    capsys.readouterr()
    assert main(["tactile", "stats", str(pressed), "--reference", str(reference), "--json"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert set(stats) == {"frame", "reference", "change"}
    assert stats["change"]["contact_energy"] > 500.0

    sensor = tmp_path / "sensor.toml"
    args = ["tactile", "calibrate", str(reference), str(pressed), "--out", str(sensor)]
    assert main([*args, "--json", "--no-progress"]) == 0
    report = json.loads(capsys.readouterr().out)["statistics"]
    assert abs(report["mean_change"]["error"]) < 0.1 * report["mean_change"]["target"]
    again = tmp_path / "again"
    assert (
        main(["tactile", "render", "--size", "96", "--config", str(sensor), "--out", str(again)])
        == 0
    )
    ours = frame_statistics(np.asarray(Image.open(again / "reference.png")))
    np.testing.assert_allclose(ours.mean_rgb, stats["reference"]["mean_rgb"], atol=4.0)

    before = sensor.read_bytes()
    assert main([*args, "--no-progress"]) == 2  # refuses to replace it without --overwrite
    assert "already exists" in capsys.readouterr().err and sensor.read_bytes() == before
    assert main(["tactile", "render", "--size", "96", "--out", str(out)]) == 2
    assert "--overwrite" in capsys.readouterr().err
