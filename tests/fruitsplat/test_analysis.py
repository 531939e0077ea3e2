"""Bruise %: the paper's count-based figure depends on splitting, the area-weighted one does not."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dexfruit.fruitsplat.analysis import BruiseThresholds, bruise_metrics, compare_metrics
from dexfruit.fruitsplat.splat import GaussianSplat


def make_splat(
    means: torch.Tensor,
    scales: torch.Tensor,
    fruit: torch.Tensor,
    bruise: torch.Tensor,
    opacity: torch.Tensor | None = None,
) -> GaussianSplat:
    n = means.shape[0]
    opacity = torch.full((n,), 0.9) if opacity is None else opacity
    return GaussianSplat(
        means=means,
        quats=torch.tensor([[1.0, 0.0, 0.0, 0.0]]).repeat(n, 1),
        log_scales=scales.log(),
        opacity_logits=torch.logit(opacity),
        sh=torch.zeros(n, 1, 3),
        fruit_logits=torch.logit(fruit),
        bruise_logits=torch.logit(bruise),
    )


def disc_scales(n: int, radius: float) -> torch.Tensor:
    """Flat discs in the xy plane: two equal scales and a thin third."""
    return torch.tensor([radius, radius, radius / 100]).repeat(n, 1)


def healthy_and_bruised(n_healthy: int, bruised_scales: torch.Tensor) -> GaussianSplat:
    n_b = bruised_scales.shape[0]
    scales = torch.cat([disc_scales(n_healthy, 0.01), bruised_scales])
    n = n_healthy + n_b
    bruise = torch.cat([torch.full((n_healthy,), 0.05), torch.full((n_b,), 0.9)])
    return make_splat(torch.zeros(n, 3), scales, torch.full((n,), 0.95), bruise)


def test_splitting_changes_count_metric_but_not_area_metric() -> None:
    # One bruised disc of radius 0.02 among 12 healthy discs of radius 0.01 (area 4 + 12 = 16).
    whole = bruise_metrics(healthy_and_bruised(12, disc_scales(1, 0.02)))
    # The same disc split into 4 of half the radius: each a quarter of the area.
    split = bruise_metrics(healthy_and_bruised(12, disc_scales(4, 0.01)))
    assert whole["bruise_pct"] == pytest.approx(100 / 13)
    assert split["bruise_pct"] == pytest.approx(100 * 4 / 16)
    assert whole["bruise_pct_area"] == pytest.approx(100 * 4 / 16, rel=1e-5)
    assert split["bruise_pct_area"] == pytest.approx(whole["bruise_pct_area"], rel=1e-5)
    assert (whole["n_fruit"], whole["n_bruised"], split["n_bruised"]) == (13, 1, 4)


def test_area_uses_two_largest_scales_and_opacity() -> None:
    """A disc's area is its two largest scales in any axis order; its thickness is ignored;
    a half-transparent Gaussian covers half as much."""
    scales = torch.tensor([[0.001, 0.02, 0.02], [0.02, 0.001, 0.02], [0.02, 0.02, 0.3]])
    opacity = torch.tensor([0.9, 0.9, 0.45])
    bruise = torch.tensor([0.9, 0.05, 0.05])
    splat = make_splat(torch.zeros(3, 3), scales, torch.full((3,), 0.9), bruise, opacity)
    # Areas up to the common 2 pi: s1 s2 * opacity.
    areas = [0.02 * 0.02 * 0.9, 0.02 * 0.02 * 0.9, 0.3 * 0.02 * 0.45]
    expected = 100 * areas[0] / sum(areas)
    assert bruise_metrics(splat)["bruise_pct_area"] == pytest.approx(expected, rel=1e-5)


def test_no_fruit_gives_zero_not_nan() -> None:
    splat = make_splat(
        torch.zeros(3, 3), disc_scales(3, 0.01), torch.full((3,), 0.1), torch.full((3,), 0.9)
    )
    metrics = bruise_metrics(splat)
    assert metrics["n_fruit"] == 0 and metrics["n_gaussians"] == 3
    assert metrics["bruise_pct"] == 0.0 and metrics["bruise_pct_area"] == 0.0
    assert not any(math.isnan(metrics[k]) for k in ("bruise_pct", "bruise_pct_area"))


def test_box_and_opacity_filter() -> None:
    means = torch.tensor([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, -0.1, 0.05], [2.0, 0.0, 0.0]])
    opacity = torch.tensor([0.9, 0.9, 0.5 / 255, 0.9])
    splat = make_splat(
        means,
        disc_scales(4, 0.01),
        torch.full((4,), 0.9),
        torch.tensor([0.1, 0.9, 0.9, 0.9]),
        opacity,
    )
    assert bruise_metrics(splat)["n_fruit"] == 3  # the faint one dropped
    boxed = bruise_metrics(splat, BruiseThresholds(box=1.0))
    assert (boxed["n_fruit"], boxed["n_bruised"]) == (2, 1)
    assert boxed["thresholds"] == {"fruit": 0.5, "bruise": 0.3, "min_opacity": 1 / 255, "box": 1.0}


@settings(max_examples=60, deadline=None)
@given(
    fruit_t=st.floats(0.0, 1.0),
    bruise_t=st.floats(0.0, 1.0),
    min_opacity=st.floats(0.0, 1.0),
    seed=st.integers(0, 2**16),
)
def test_thresholds_respected(
    fruit_t: float, bruise_t: float, min_opacity: float, seed: int
) -> None:
    g = torch.Generator().manual_seed(seed)
    n = 50
    fruit, bruise = torch.rand(n, generator=g), torch.rand(n, generator=g)
    opacity = torch.rand(n, generator=g).clamp(1e-4, 1 - 1e-4)
    splat = make_splat(
        torch.zeros(n, 3),
        torch.rand(n, 3, generator=g) + 0.01,
        fruit.clamp(1e-4, 1 - 1e-4),
        bruise.clamp(1e-4, 1 - 1e-4),
        opacity,
    )
    t = BruiseThresholds(fruit=fruit_t, bruise=bruise_t, min_opacity=min_opacity)
    m = bruise_metrics(splat, t)
    kept = (splat.fruit_prob > fruit_t) & (splat.opacities >= min_opacity)
    bruised = kept & (splat.bruise_prob > bruise_t)
    assert m["n_fruit"] == int(kept.sum()) and m["n_bruised"] == int(bruised.sum())
    assert 0.0 <= m["bruise_pct_area"] <= 100.0
    expected = 100 * m["n_bruised"] / m["n_fruit"] if m["n_fruit"] else 0.0
    assert m["bruise_pct"] == pytest.approx(expected)
    # A higher bruise threshold can only lower both figures.
    stricter = bruise_metrics(
        splat, BruiseThresholds(fruit_t, min(1.0, bruise_t + 0.2), min_opacity)
    )
    assert stricter["bruise_pct"] <= m["bruise_pct"]
    assert stricter["bruise_pct_area"] <= m["bruise_pct_area"] + 1e-9


@pytest.mark.parametrize(
    "kwargs", [{"fruit": 1.5}, {"bruise": -0.1}, {"min_opacity": float("nan")}, {"box": 0.0}]
)
def test_invalid_thresholds_refused(kwargs: dict) -> None:
    with pytest.raises(ValueError):
        BruiseThresholds(**kwargs)


def test_compare_metrics_delta_and_threshold_check() -> None:
    pre = healthy_and_bruised(12, disc_scales(1, 0.02))
    post = healthy_and_bruised(12, disc_scales(3, 0.02))
    result = compare_metrics(bruise_metrics(pre), bruise_metrics(post))
    assert set(result) == {"pre", "post", "delta"}
    for key in ("bruise_pct", "bruise_pct_area"):
        assert result["delta"][key] == pytest.approx(result["post"][key] - result["pre"][key])
        assert result["delta"][key] > 0
    with pytest.raises(ValueError, match="different thresholds"):
        compare_metrics(bruise_metrics(pre), bruise_metrics(post, BruiseThresholds(bruise=0.5)))
