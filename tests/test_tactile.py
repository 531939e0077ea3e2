"""The shared tactile preprocessing: hand-checked values, errors and invariants."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dexfruit.tactile import (
    GAIN,
    REFERENCE_PIXELS,
    TAU,
    contact_energy,
    difference_image,
    in_contact,
    tactile_energy,
    to_gray,
)


def test_constants_match_the_paper() -> None:
    assert GAIN == 8.0
    assert REFERENCE_PIXELS == 224 * 224
    assert TAU == 500.0


def test_to_gray_is_the_channel_mean() -> None:
    image = np.array([[[10, 20, 30], [255, 255, 254]]], dtype=np.uint8)
    gray = to_gray(image)
    assert gray.dtype == np.float32
    np.testing.assert_allclose(gray, [[20.0, 764.0 / 3.0]])


@given(
    st.lists(st.integers(1, 5), min_size=2, max_size=4).flatmap(
        lambda shape: arrays(np.uint8, (*shape, 3))
    )
)
def test_to_gray_is_bit_identical_to_the_float32_channel_sum(image: np.ndarray) -> None:
    """Stores recorded with the channel-sum version keep matching what inference computes."""
    expected = image.sum(axis=-1, dtype=np.float32) / np.float32(3.0)
    gray = to_gray(image)
    assert gray.dtype == np.float32 and gray.shape == image.shape[:-1]
    np.testing.assert_array_equal(gray, expected)


def test_difference_image_by_hand() -> None:
    frame = np.array([[[10, 20, 30], [0, 0, 0]], [[100, 100, 100], [3, 0, 0]]], dtype=np.uint8)
    reference = np.array(
        [[[9, 19, 29], [200, 200, 200]], [[101, 101, 101], [0, 0, 0]]], dtype=np.uint8
    )
    # Grey differences 1, 200, 1, 1; times 8 -> 8, 1600 (clipped to 255), 8, 8.
    expected = np.array([[8, 255], [8, 8]], dtype=np.uint8)
    diff = difference_image(frame, reference)
    assert diff.dtype == np.uint8
    np.testing.assert_array_equal(diff, expected)
    # A third of a grey level times 8 is 2.67, rounded to 3.
    one = np.array([[[1, 0, 0]]], dtype=np.uint8)
    assert difference_image(one, np.zeros_like(one))[0, 0] == 3
    np.testing.assert_array_equal(difference_image(one, np.zeros_like(one), gain=3.0), [[1]])


def test_contact_energy_by_hand() -> None:
    diff = np.array([[255, 0], [0, 0]], dtype=np.uint8)
    assert contact_energy(diff) == pytest.approx(REFERENCE_PIXELS * 0.25)
    diff = np.array([[51, 102], [0, 255]], dtype=np.uint8)
    expected = REFERENCE_PIXELS * (0.2**2 + 0.4**2 + 1.0) / 4
    assert contact_energy(diff) == pytest.approx(expected)
    assert isinstance(contact_energy(diff), float)


def test_energy_is_the_paper_sum_at_224() -> None:
    rng = np.random.default_rng(0)
    diff = rng.integers(0, 256, size=(224, 224), dtype=np.uint8)
    paper = float(np.sum((diff / 255.0) ** 2))
    assert contact_energy(diff) == pytest.approx(paper)


def test_in_contact_threshold() -> None:
    assert in_contact(TAU) is True
    assert in_contact(TAU - 1e-9) is False
    np.testing.assert_array_equal(in_contact(np.array([0.0, 499.0, 500.0, 4000.0])), [0, 0, 1, 1])
    assert in_contact(10.0, tau=5.0) is True


def test_tactile_energy_composes() -> None:
    rng = np.random.default_rng(1)
    frame = rng.integers(0, 256, size=(8, 8, 3), dtype=np.uint8)
    reference = rng.integers(0, 256, size=(8, 8, 3), dtype=np.uint8)
    expected = contact_energy(difference_image(frame, reference))
    assert tactile_energy(frame, reference) == pytest.approx(expected)


@pytest.mark.parametrize(
    ("frame", "reference", "message"),
    [
        (np.zeros((4, 4, 3), np.uint8), np.zeros((4, 5, 3), np.uint8), "shapes differ"),
        (np.zeros((4, 4, 3), np.float32), np.zeros((4, 4, 3), np.uint8), "uint8"),
        (np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4, 3), np.int16), "uint8"),
        (np.zeros((4, 4, 4), np.uint8), np.zeros((4, 4, 4), np.uint8), r"\(\.\.\., H, W, 3\)"),
        (np.zeros((4, 3), np.uint8), np.zeros((4, 3), np.uint8), r"\(\.\.\., H, W, 3\)"),
    ],
)
def test_difference_image_rejects_bad_input(
    frame: np.ndarray, reference: np.ndarray, message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        difference_image(frame, reference)


def test_contact_energy_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="uint8"):
        contact_energy(np.zeros((4, 4), np.float64))
    with pytest.raises(ValueError, match="H, W"):
        contact_energy(np.zeros(4, np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        to_gray(np.zeros((2, 2, 3), np.float32))


_images = st.tuples(st.integers(1, 6), st.integers(1, 6)).flatmap(
    lambda hw: st.tuples(
        arrays(np.uint8, (3, *hw, 3)),
        arrays(np.uint8, (3, *hw, 3)),
    )
)


@given(_images)
def test_energy_properties(pair: tuple[np.ndarray, np.ndarray]) -> None:
    frames, references = pair
    batch = tactile_energy(frames, references)
    assert batch.shape == (3,)
    assert np.all(batch >= 0.0)
    np.testing.assert_allclose(batch, tactile_energy(references, frames))
    singles = [tactile_energy(f, r) for f, r in zip(frames, references, strict=True)]
    np.testing.assert_allclose(batch, singles)
    np.testing.assert_array_equal(tactile_energy(frames, frames), 0.0)
    assert np.all(batch <= REFERENCE_PIXELS)
