"""The simulated DenseTact: geometry convention and calibration against the paper's E."""

import math

import numpy as np
import pytest

from dexfruit.sim.densetact import (
    DenseTactConfig,
    DenseTactSensor,
    dome_geometry,
    make_background,
    render,
    sphere_indentation,
)
from dexfruit.tactile import TAU, contact_energy, difference_image, tactile_energy, to_gray

R = 0.0125
BALL = 0.015  # radius of the calibration sphere (m)


def press(sensor: DenseTactSensor, depth_mm: float, angle_deg: float = 0.0) -> np.ndarray:
    """Indentation of the calibration sphere pushed ``depth_mm`` into the dome."""
    angle = math.radians(angle_deg)
    direction = np.array([math.sin(angle), 0.0, math.cos(angle)])
    centre = (R + BALL - depth_mm * 1e-3) * direction
    return sphere_indentation(sensor.geometry, centre, BALL)


@pytest.fixture(scope="module")
def sensor224() -> DenseTactSensor:
    return DenseTactSensor(DenseTactConfig(resolution=224), rng=7)


@pytest.fixture(scope="module")
def sensor96() -> DenseTactSensor:
    return DenseTactSensor(DenseTactConfig(resolution=96), rng=7)


def energy(sensor: DenseTactSensor, depth_mm: float, angle_deg: float = 0.0) -> float:
    reference = sensor.reference_frame()
    return tactile_energy(sensor.frame(press(sensor, depth_mm, angle_deg)), reference)


def test_pixel_to_sensor_frame_convention() -> None:
    n = 8
    geometry = dome_geometry(DenseTactConfig(resolution=n))
    # Pixel (row 3, col 4) sits just right of and above the centre.
    x, y, z = geometry.points[3, 4]
    assert x == pytest.approx((4.5 / n * 2 - 1) * R)
    assert y == pytest.approx(-(3.5 / n * 2 - 1) * R)
    assert z == pytest.approx(math.sqrt(R * R - x * x - y * y))
    assert not geometry.mask[0, 0] and geometry.mask[3, 4]
    np.testing.assert_array_equal(geometry.points[0, 0], 0.0)
    # Columns grow with +x, rows grow with -y.
    assert geometry.points[3, 5, 0] > geometry.points[3, 4, 0]
    assert geometry.points[4, 4, 1] < geometry.points[3, 4, 1]


def test_dome_geometry_is_a_hemisphere() -> None:
    geometry = dome_geometry(DenseTactConfig(resolution=96))
    mask = geometry.mask
    assert mask.sum() == pytest.approx(math.pi / 4 * 96 * 96, rel=0.02)
    np.testing.assert_allclose(np.linalg.norm(geometry.normals[mask], axis=-1), 1.0)
    np.testing.assert_allclose(np.linalg.norm(geometry.points[mask], axis=-1), R)
    assert np.all(geometry.points[mask][:, 2] > 0.0)
    assert not geometry.points.flags.writeable


def test_sphere_indentation_at_apex() -> None:
    geometry = dome_geometry(DenseTactConfig(resolution=224))
    indentation = sphere_indentation(geometry, np.array([0.0, 0.0, R + BALL - 0.15e-3]), BALL)
    assert indentation.max() == pytest.approx(0.15e-3, rel=0.01)
    assert np.all(indentation >= 0.0)
    assert np.all(indentation[~geometry.mask] == 0.0)
    # Contact radius of two spheres overlapping by d: sqrt(2 d R1 R2 / (R1 + R2)).
    radius_px = math.sqrt(2 * 0.15e-3 * R * BALL / (R + BALL)) / (2 * R / 224)
    assert (indentation > 0).sum() == pytest.approx(math.pi * radius_px**2, rel=0.1)


def test_background_looks_like_a_densetact() -> None:
    cfg = DenseTactConfig(resolution=96)
    background = make_background(cfg, np.random.default_rng(0))
    geometry = dome_geometry(cfg)
    assert background.dtype == np.float32 and background.shape == (96, 96, 3)
    assert np.all(background[~geometry.mask] == 0.0)
    assert background.min() >= 0.0 and background.max() <= 255.0
    inside = background[geometry.mask]
    assert 40.0 < inside.mean() < 160.0
    # Blue-dominant overall; each LED's colour is strongest in its own sector: red
    # lower-left, green upper-left, blue right (where the dome is also brightest).
    assert np.argmax(inside.mean(axis=0)) == 2
    lower_left = background[60:90, 10:40].mean(axis=(0, 1))
    upper_left = background[6:36, 10:40].mean(axis=(0, 1))
    right = background[33:63, 66:90].mean(axis=(0, 1))
    share = np.array([lower_left, upper_left, right]) / np.array(
        [lower_left, upper_left, right]
    ).sum(1, keepdims=True)
    assert np.argmax(share[:, 0]) == 0 and np.argmax(share[:, 1]) == 1
    assert np.argmax(share[:, 2]) == 2 and right.mean() > lower_left.mean()
    # A dense speckle: pixel-to-pixel variation inside the dome.
    gray = background.mean(axis=-1)
    assert np.std(np.diff(gray, axis=1)[geometry.mask[:, 1:] & geometry.mask[:, :-1]]) > 2.0
    # Each physical sensor has its own pattern.
    other = make_background(cfg, np.random.default_rng(1))
    assert np.abs(other - background).mean() > 2.0


def test_unpressed_frames_differ_by_noise_only(sensor224: DenseTactSensor) -> None:
    first, second = sensor224.reference_frame(), sensor224.reference_frame()
    assert first.dtype == np.uint8 and first.shape == (224, 224, 3)
    assert not np.array_equal(first, second)
    assert np.abs(first.astype(float) - sensor224.background).mean() < 1.5
    assert tactile_energy(first, second) < 100.0
    zeros = np.zeros((224, 224))
    assert tactile_energy(sensor224.frame(zeros), first) < 100.0


def test_light_press_is_a_contact(sensor224: DenseTactSensor) -> None:
    e = energy(sensor224, 0.3)  # the depth of a medium strawberry's hold
    assert 1000.0 <= e <= 8000.0  # the real sensor's light press: ~2800
    assert energy(sensor224, 0.1) >= TAU


def test_energy_grows_with_depth(sensor224: DenseTactSensor) -> None:
    depths = [0.02, 0.05, 0.1, 0.15, 0.3, 0.5, 1.0, 1.5]
    energies = [energy(sensor224, d) for d in depths]
    assert all(a < b for a, b in zip(energies, energies[1:], strict=False)), energies


def test_off_centre_press(sensor224: DenseTactSensor) -> None:
    assert energy(sensor224, 0.15, angle_deg=45.0) >= TAU


def test_raw_grey_change_like_the_real_sensor(sensor224: DenseTactSensor) -> None:
    reference = sensor224.reference_frame()
    indentation = press(sensor224, 0.15)
    frame = sensor224.frame(indentation)
    change = np.abs(to_gray(frame) - to_gray(reference))
    assert 2.0 <= change[indentation > 0].mean() <= 15.0
    assert 10.0 <= np.percentile(change[sensor224.geometry.mask], 99) <= 80.0


def test_energy_does_not_depend_on_resolution(
    sensor224: DenseTactSensor, sensor96: DenseTactSensor
) -> None:
    for depth in (0.05, 0.15, 0.5):
        ratio = energy(sensor96, depth) / energy(sensor224, depth)
        assert 1 / 1.6 <= ratio <= 1.6, (depth, ratio)


def test_press_leaves_the_outside_black(sensor96: DenseTactSensor) -> None:
    frame = sensor96.frame(press(sensor96, 1.0, angle_deg=70.0))
    assert frame[~sensor96.geometry.mask].max() <= 6


def test_same_seed_same_images() -> None:
    cfg = DenseTactConfig(resolution=96)
    a, b = DenseTactSensor(cfg, rng=3), DenseTactSensor(cfg, rng=3)
    np.testing.assert_array_equal(a.background, b.background)
    np.testing.assert_array_equal(a.reference_frame(), b.reference_frame())
    np.testing.assert_array_equal(a.frame(press(a, 0.3)), b.frame(press(b, 0.3)))
    frame = render(a.background, press(a, 0.3), cfg, np.random.default_rng(5))
    again = render(a.background, press(a, 0.3), cfg, np.random.default_rng(5))
    np.testing.assert_array_equal(frame, again)


def test_render_rejects_bad_input() -> None:
    cfg = DenseTactConfig(resolution=32)
    background = make_background(cfg, np.random.default_rng(0))
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="background"):
        render(background[:16], np.zeros((32, 32)), cfg, rng)
    with pytest.raises(ValueError, match="indentation"):
        render(background, np.zeros((32, 31)), cfg, rng)
    with pytest.raises(ValueError, match=">= 0"):
        render(background, np.full((32, 32), -1e-4), cfg, rng)
    with pytest.raises(ValueError, match=">= 0"):
        render(background, np.full((32, 32), np.nan), cfg, rng)


def test_config_is_checked() -> None:
    with pytest.raises(ValueError, match="differ in length"):
        DenseTactConfig(smoothing_sigmas_mm=(1.0,), smoothing_weights=(0.5, 0.5))
    with pytest.raises(ValueError, match="resolution"):
        DenseTactConfig(resolution=4)


def test_difference_image_of_a_press_is_local(sensor224: DenseTactSensor) -> None:
    """Far from a press near the rim the image stays unchanged."""
    reference = sensor224.reference_frame()
    diff = difference_image(sensor224.frame(press(sensor224, 0.15, angle_deg=60.0)), reference)
    # Press at +x; the far left part of the dome only sees noise.
    assert contact_energy(diff[:, :60]) < 100.0
    assert contact_energy(diff[:, 112:]) > contact_energy(diff[:, :60])
