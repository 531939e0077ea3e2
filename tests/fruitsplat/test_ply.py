"""3DGS PLY export: the standard layout viewers read, a lossless round trip, clear refusals."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import plyfile
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dexfruit.fruitsplat.errors import FruitSplatError
from dexfruit.fruitsplat.ply import read_ply, write_ply
from dexfruit.fruitsplat.splat import GaussianSplat


def random_splat(n: int, degree: int, seed: int = 0) -> GaussianSplat:
    g = torch.Generator().manual_seed(seed)
    return GaussianSplat(
        means=torch.randn(n, 3, generator=g),
        quats=torch.randn(n, 4, generator=g),
        log_scales=torch.randn(n, 3, generator=g) - 3.0,
        opacity_logits=torch.randn(n, generator=g),
        sh=torch.randn(n, (degree + 1) ** 2, 3, generator=g),
        fruit_logits=4.0 * torch.randn(n, generator=g),
        bruise_logits=4.0 * torch.randn(n, generator=g),
    )


@settings(max_examples=25, deadline=None)
@given(n=st.integers(0, 40), degree=st.integers(0, 3), seed=st.integers(0, 2**16))
def test_round_trip(n: int, degree: int, seed: int) -> None:
    splat = random_splat(n, degree, seed)
    with tempfile.TemporaryDirectory() as tmp:
        write_ply(Path(tmp) / "splat.ply", splat)
        back = read_ply(Path(tmp) / "splat.ply")
    assert len(back) == n and back.sh_degree == degree
    for name in ("means", "quats", "log_scales", "opacity_logits", "sh"):
        torch.testing.assert_close(getattr(back, name), getattr(splat, name), rtol=0, atol=0)
    # Labels are stored as float32 probabilities: compare those, not the logits.
    torch.testing.assert_close(back.fruit_prob, splat.fruit_prob, rtol=0, atol=2e-6)
    torch.testing.assert_close(back.bruise_prob, splat.bruise_prob, rtol=0, atol=2e-6)


def test_standard_3dgs_layout(tmp_path: Path) -> None:
    """Property names, order and types as the 3DGS code writes them; f_rest channel-major."""
    splat = random_splat(5, 2)
    write_ply(tmp_path / "s.ply", splat)
    ply = plyfile.PlyData.read(str(tmp_path / "s.ply"))
    assert not ply.text and ply.byte_order == "<"
    vertex = ply["vertex"]
    names = [p.name for p in vertex.properties]
    rest = [f"f_rest_{i}" for i in range(24)]
    assert names == (
        ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", *rest, "opacity"]
        + ["scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3", "fruit", "bruise"]
    )
    assert all(p.val_dtype in ("f4", "float32") for p in vertex.properties)
    data = vertex.data
    # Channel-major: f_rest_0..7 are red of coefficients 1..8, f_rest_8 is green of 1.
    np.testing.assert_array_equal(data["f_rest_0"], splat.sh[:, 1, 0].numpy())
    np.testing.assert_array_equal(data["f_rest_7"], splat.sh[:, 8, 0].numpy())
    np.testing.assert_array_equal(data["f_rest_8"], splat.sh[:, 1, 1].numpy())
    np.testing.assert_array_equal(data["f_rest_23"], splat.sh[:, 8, 2].numpy())
    np.testing.assert_array_equal(data["rot_0"], splat.quats[:, 0].numpy())
    np.testing.assert_array_equal(data["nx"], np.zeros(5, np.float32))
    np.testing.assert_allclose(data["bruise"], splat.bruise_prob.numpy(), atol=1e-7)
    assert ((data["fruit"] >= 0) & (data["fruit"] <= 1)).all()


def test_saturated_labels_read_back_finite(tmp_path: Path) -> None:
    splat = random_splat(3, 0)
    splat.fruit_logits = torch.tensor([-200.0, 0.0, 200.0])
    write_ply(tmp_path / "s.ply", splat)
    back = read_ply(tmp_path / "s.ply")
    assert torch.isfinite(back.fruit_logits).all()
    assert back.fruit_prob[0] < 1e-5 and back.fruit_prob[2] > 1 - 1e-5


def test_write_is_atomic_and_leaves_no_temp_files(tmp_path: Path) -> None:
    path = tmp_path / "s.ply"
    write_ply(path, random_splat(4, 1))
    bad = random_splat(4, 1)
    bad.sh = object()  # type: ignore[assignment]  # fails inside write_ply
    with pytest.raises(AttributeError):
        write_ply(path, bad)
    assert [p.name for p in tmp_path.iterdir()] == ["s.ply"]
    assert len(read_ply(path)) == 4
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # not a temp file's 0600


def _write_vertex(path: Path, names: list[str]) -> None:
    vertex = np.zeros(2, dtype=[(name, "<f4") for name in names])
    plyfile.PlyData([plyfile.PlyElement.describe(vertex, "vertex")]).write(str(path))


PLAIN_3DGS = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity"] + [
    *(f"scale_{i}" for i in range(3)),
    *(f"rot_{i}" for i in range(4)),
]


def test_plain_3dgs_ply_without_labels_is_refused(tmp_path: Path) -> None:
    _write_vertex(tmp_path / "plain.ply", PLAIN_3DGS)
    with pytest.raises(FruitSplatError, match="without FruitSplat labels.*fruit, bruise"):
        read_ply(tmp_path / "plain.ply")


def test_minimal_labelled_ply_reads(tmp_path: Path) -> None:
    """No normals, degree 0: what other exporters write, plus our labels."""
    _write_vertex(tmp_path / "min.ply", PLAIN_3DGS + ["fruit", "bruise"])
    back = read_ply(tmp_path / "min.ply")
    assert len(back) == 2 and back.sh_degree == 0


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"not a ply at all\n", "not a readable PLY"),
        (None, "no splat file"),
    ],
)
def test_unreadable_files_are_refused(tmp_path: Path, content: bytes | None, message: str) -> None:
    path = tmp_path / "x.ply"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(FruitSplatError, match=message):
        read_ply(path)


def test_point_cloud_ply_is_not_a_splat(tmp_path: Path) -> None:
    _write_vertex(tmp_path / "cloud.ply", ["x", "y", "z", "red", "green", "blue"])
    with pytest.raises(FruitSplatError, match="not a 3DGS splat PLY: it lacks f_dc_0"):
        read_ply(tmp_path / "cloud.ply")


def test_bad_sh_count_is_refused(tmp_path: Path) -> None:
    _write_vertex(tmp_path / "sh.ply", PLAIN_3DGS + ["fruit", "bruise", "f_rest_0", "f_rest_1"])
    with pytest.raises(FruitSplatError, match="2 f_rest_"):
        read_ply(tmp_path / "sh.ply")
