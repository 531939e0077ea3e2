"""Bruise %: the paper's count-based figure depends on splitting and hidden Gaussians; the
shown-area one measures the bruised surface share."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import example, given, settings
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


def skin(n: int, cap_deg: float) -> dict[str, torch.Tensor]:
    """A unit-sphere "fruit" of n tangent discs (Fibonacci points), bruised on the polar
    cap within `cap_deg` of +z: a bruised surface share of (1 - cos cap) / 2."""
    i = torch.arange(n, dtype=torch.float64) + 0.5
    z = 1 - 2 * i / n
    phi = i * math.pi * (3 - math.sqrt(5))
    ring = (1 - z**2).sqrt()
    normal = torch.stack([ring * phi.cos(), ring * phi.sin(), z], dim=1).float()
    # The rotation taking +z to the normal (wxyz; no point is exactly at -z).
    quats = torch.stack([1 + normal[:, 2], -normal[:, 1], normal[:, 0], 0 * normal[:, 0]], 1)
    radius = math.sqrt(4 * math.pi / n) / 1.5
    bruised = normal[:, 2] > math.cos(math.radians(cap_deg))
    return {
        "means": normal,
        "quats": torch.nn.functional.normalize(quats, dim=1),
        "scales": disc_scales(n, radius),
        "bruise": torch.where(bruised, 0.9, 0.05),
    }


def skin_splat(parts: dict[str, torch.Tensor]) -> GaussianSplat:
    n = len(parts["means"])
    splat = make_splat(parts["means"], parts["scales"], torch.full((n,), 0.95), parts["bruise"])
    return GaussianSplat(**{**splat.tensors(), "quats": parts["quats"]})


def split_bruised(parts: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Each bruised disc replaced by 4 of half its size tiling it (same surface)."""
    bruised = parts["bruise"] > 0.5
    out = {k: [v[~bruised]] for k, v in parts.items()}
    scales = parts["scales"][bruised]
    tangent = torch.nn.functional.normalize(
        torch.linalg.cross(parts["means"][bruised], torch.tensor([[1.0, 0.0, 0.0]]), dim=1), dim=1
    )
    other = torch.linalg.cross(parts["means"][bruised], tangent, dim=1)
    for du, dv in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        offset = (du * tangent + dv * other) * scales[:, :1] / 2
        out["means"].append(parts["means"][bruised] + offset)
        out["quats"].append(parts["quats"][bruised])
        out["scales"].append(scales / 2)
        out["bruise"].append(parts["bruise"][bruised])
    return {k: torch.cat(v) for k, v in out.items()}


def test_area_metric_measures_the_bruised_surface_share() -> None:
    """On a sphere bruised on a 40-degree cap (11.7 % of its surface) the area metric finds
    the share, and keeps it when the bruise is split finer, while the count metric moves."""
    true_pct = 100 * (1 - math.cos(math.radians(40))) / 2
    parts = skin(800, 40)
    whole = bruise_metrics(skin_splat(parts))
    split = bruise_metrics(skin_splat(split_bruised(parts)))
    assert whole["bruise_pct_area"] == pytest.approx(true_pct, abs=1.5)
    assert split["bruise_pct_area"] == pytest.approx(whole["bruise_pct_area"], abs=1.0)
    assert split["bruise_pct"] > 2 * whole["bruise_pct"]  # 4 Gaussians per bruised disc
    assert split["n_bruised"] == 4 * whole["n_bruised"]


def test_area_metric_ignores_hidden_gaussians() -> None:
    """Unbruised Gaussians inside the fruit dilute the count, not the shown area."""
    parts = skin(800, 40)
    g = torch.Generator().manual_seed(0)
    inner = 150
    core = {
        "means": torch.nn.functional.normalize(torch.randn(inner, 3, generator=g), dim=1) * 0.5,
        "quats": torch.tensor([[1.0, 0.0, 0.0, 0.0]]).repeat(inner, 1),
        "scales": torch.full((inner, 3), 0.1),
        "bruise": torch.full((inner,), 0.05),
    }
    filled = {k: torch.cat([parts[k], core[k]]) for k in parts}
    hollow, full = bruise_metrics(skin_splat(parts)), bruise_metrics(skin_splat(filled))
    assert full["bruise_pct"] < 0.9 * hollow["bruise_pct"]
    assert full["bruise_pct_area"] == pytest.approx(hollow["bruise_pct_area"], abs=0.3)


def healthy_and_bruised(n_healthy: int, bruised_scales: torch.Tensor) -> GaussianSplat:
    n_b = bruised_scales.shape[0]
    scales = torch.cat([disc_scales(n_healthy, 0.01), bruised_scales])
    n = n_healthy + n_b
    bruise = torch.cat([torch.full((n_healthy,), 0.05), torch.full((n_b,), 0.9)])
    means = torch.randn(n, 3, generator=torch.Generator().manual_seed(n)) * 0.1
    return make_splat(means, scales, torch.full((n,), 0.95), bruise)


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


@settings(max_examples=15, deadline=None)  # each example renders 2 x 42 views
@given(
    fruit_t=st.floats(0.0, 1.0),
    bruise_t=st.floats(0.0, 1.0),
    min_opacity=st.floats(0.0, 1.0),
    seed=st.integers(0, 2**16),
)
# All kept Gaussians bruised: bruise_pct_area came out at 100.00000000000001.
@example(fruit_t=0.0, bruise_t=0.0, min_opacity=0.0, seed=320)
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
