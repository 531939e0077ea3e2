import pytest
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from dexfruit.fruitsplat.rasterize import Render, rasterize, spherical_harmonics
from dexfruit.fruitsplat.rasterize.cpu import FusedProjection
from dexfruit.fruitsplat.rasterize.projection import ALPHA_MIN, project, quat_to_rotmat

WIDTH, HEIGHT = 40, 32
K = torch.tensor([[40.0, 0.0, 20.0], [0.0, 40.0, 16.0], [0.0, 0.0, 1.0]])
VIEWMAT = torch.eye(4)
BACKGROUND = torch.tensor([0.2, 0.4, 0.6, 0.0, 1.0])
NAMES = ("means", "quats", "scales", "opacities", "colors", "means2d")


def scene(n: int, seed: int, channels: int = 5, dtype: torch.dtype = torch.float32) -> list:
    """Gaussians in front of the camera, mostly in view, as leaf tensors needing grad."""
    g = torch.Generator().manual_seed(seed)
    means = torch.randn(n, 3, generator=g) * torch.tensor([0.8, 0.6, 0.5])
    means[:, 2] += 3.0
    quats = torch.randn(n, 4, generator=g)
    scales = torch.rand(n, 3, generator=g) * 0.12 + 0.02
    opacities = torch.rand(n, generator=g) * 0.85 + 0.1
    colors = torch.rand(n, channels, generator=g)
    return [t.to(dtype).requires_grad_() for t in (means, quats, scales, opacities, colors)]


def render_and_grads(params: list, backend: str, geometry_channels: int | None, seed: int):
    for p in params:
        p.grad = None
    r = rasterize(
        *params, VIEWMAT, K, WIDTH, HEIGHT, BACKGROUND, geometry_channels, backend=backend
    )
    r.means2d.retain_grad()
    g = torch.Generator().manual_seed(seed)
    weights = torch.rand(r.image.shape, generator=g)
    (
        (r.image * weights).sum() + (r.alpha * torch.rand(r.alpha.shape, generator=g)).sum()
    ).backward()
    return r, [p.grad.clone() for p in params] + [r.means2d.grad.clone()]


def straddles_alpha_cutoff(params: list) -> bool:
    """Whether a Gaussian's alpha at some pixel centre lies within float rounding of the
    1/255 cut-off (5e-8, ~1e-5 relative): there two correct backends may round to opposite
    sides and differ by up to 1/255 of that pixel (seen once: alpha 0.0039215689 against
    1/255 = 0.0039215686)."""
    means, quats, scales, opacities, _ = (p.detach() for p in params)
    proj = project(means, quats, scales, VIEWMAT, K, WIDTH, HEIGHT)
    ys, xs = torch.meshgrid(torch.arange(HEIGHT) + 0.5, torch.arange(WIDTH) + 0.5, indexing="ij")
    dx = proj.means2d[:, 0, None, None] - xs
    dy = proj.means2d[:, 1, None, None] - ys
    a, b, c = (proj.conics[:, i, None, None] for i in range(3))
    alpha = opacities[:, None, None] * torch.exp(-(0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy))
    return bool(((alpha - ALPHA_MIN).abs() < 5e-8)[proj.valid].any())


@settings(max_examples=4, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n=st.integers(50, 300),
    geometry_channels=st.sampled_from([None, 3]),
)
def test_cpu_kernel_matches_dense_reference(seed: int, n: int, geometry_channels: int | None):
    params = scene(n, seed)
    assume(not straddles_alpha_cutoff(params))
    cpu, cpu_grads = render_and_grads(params, "cpu", geometry_channels, seed)
    dense, dense_grads = render_and_grads(params, "dense", geometry_channels, seed)
    torch.testing.assert_close(cpu.image, dense.image, atol=1e-4, rtol=0)
    torch.testing.assert_close(cpu.alpha, dense.alpha, atol=1e-4, rtol=0)
    assert torch.equal(cpu.radii, dense.radii)
    for name, a, b in zip(NAMES, cpu_grads, dense_grads, strict=True):
        scale = b.abs().max().item()
        assert scale > 0, name
        torch.testing.assert_close(a, b, atol=1e-3 * scale, rtol=1e-3, msg=name)


@pytest.mark.parametrize("backend", ["cpu", "dense"])
def test_geometry_channels_stop_mask_gradients_reaching_geometry(backend: str):
    for geometry_channels in (3, None):
        params = scene(120, seed=3)
        r = rasterize(*params, VIEWMAT, K, WIDTH, HEIGHT, BACKGROUND, geometry_channels, backend)
        r.image[..., 3:].square().sum().backward()
        means, quats, scales, opacities, colors = (p.grad for p in params)
        geometry = [means, quats, scales, opacities]
        assert colors[:, 3:].abs().sum() > 0 and colors[:, :3].abs().sum() == 0
        if geometry_channels == 3:
            assert all(g.abs().sum() == 0 for g in geometry)
        else:
            assert all(g.abs().sum() > 0 for g in geometry)


def test_dense_pixel_chunks_match_one_chunk(monkeypatch: pytest.MonkeyPatch):
    from dexfruit.fruitsplat.rasterize import dense

    params = scene(60, seed=9)
    whole, whole_grads = render_and_grads(params, "dense", 3, seed=9)
    monkeypatch.setattr(dense, "CHUNK_ELEMENTS", 60 * 100)  # 13 checkpointed chunks
    chunked, chunked_grads = render_and_grads(params, "dense", 3, seed=9)
    torch.testing.assert_close(chunked.image, whole.image)
    for a, b in zip(chunked_grads, whole_grads, strict=True):
        torch.testing.assert_close(a, b)


def test_geometry_channels_out_of_range_are_refused():
    with pytest.raises(ValueError, match="geometry_channels"):
        rasterize(*scene(5, seed=1), VIEWMAT, K, WIDTH, HEIGHT, geometry_channels=6)


def test_dense_reference_gradcheck():
    params = scene(3, seed=5, channels=2, dtype=torch.float64)
    params[2].data *= 4  # large enough to cover much of a 6x6 view
    k = torch.tensor([[8.0, 0.0, 3.0], [0.0, 8.0, 3.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    background = torch.tensor([0.3, 0.7], dtype=torch.float64)

    def image(*p: torch.Tensor) -> torch.Tensor:
        return rasterize(*p, VIEWMAT.double(), k, 6, 6, background, backend="dense").image

    assert torch.autograd.gradcheck(image, params, eps=1e-6, atol=1e-5)


@pytest.mark.parametrize("backend", ["cpu", "dense"])
def test_hidden_gaussians_leave_the_background(backend: str):
    means, quats, scales, opacities, colors = scene(3, seed=7)
    with torch.no_grad():
        means[0] = torch.tensor([0.0, 0.0, -2.0])  # behind the camera
        means[1] = torch.tensor([40.0, 0.0, 3.0])  # far right of the image
        means[2] = torch.tensor([0.0, 0.0, 0.005])  # nearer than the near plane
    r = rasterize(
        means,
        quats,
        scales,
        opacities,
        colors,
        VIEWMAT,
        K,
        WIDTH,
        HEIGHT,
        BACKGROUND,
        backend=backend,
    )
    assert isinstance(r, Render)
    assert r.radii.tolist() == [0, 0, 0]
    assert torch.all(r.alpha == 0)
    torch.testing.assert_close(r.image, BACKGROUND.expand(HEIGHT, WIDTH, 5))


@pytest.mark.parametrize("backend", ["cpu", "dense"])
def test_background_shows_where_alpha_is_zero(backend: str):
    params = scene(1, seed=2)
    with torch.no_grad():
        params[0][0] = torch.tensor([0.0, 0.0, 3.0])
        params[2][0] = 0.1
    r = rasterize(*params, VIEWMAT, K, WIDTH, HEIGHT, BACKGROUND, backend=backend)
    assert r.alpha[16, 20] > 0.05 and r.alpha[0, 0] == 0
    torch.testing.assert_close(r.image[0, 0], BACKGROUND)
    expected = r.image[16, 20] - (1 - r.alpha[16, 20]) * BACKGROUND
    torch.testing.assert_close(expected, params[4][0] * r.alpha[16, 20])


def test_projection_matches_gsplat_torch_reference():
    from gsplat.cuda._torch_impl import _fully_fused_projection

    means, quats, scales, *_ = (p.detach().double() for p in scene(200, seed=11))
    viewmat = torch.eye(4, dtype=torch.float64)
    viewmat[:3, :3] = quat_to_rotmat(torch.tensor([[0.98, 0.1, -0.15, 0.05]]))[0].double()
    viewmat[:3, 3] = torch.tensor([0.1, -0.2, 0.3])
    k = K.double()
    rot = quat_to_rotmat(quats)
    covars = rot @ torch.diag_embed(scales**2) @ rot.transpose(1, 2)
    _, means2d, depths, conics, _ = _fully_fused_projection(
        means, covars, viewmat[None], k[None], WIDTH, HEIGHT
    )
    ours = project(means, quats, scales, viewmat, k, WIDTH, HEIGHT)
    v = ours.valid
    assert v.sum() > 100
    torch.testing.assert_close(ours.means2d[v], means2d[0][v])
    torch.testing.assert_close(ours.depths, depths[0])
    torch.testing.assert_close(ours.conics[v], conics[0][v])


def test_fused_projection_matches_torch_projection():
    means, quats, scales, *_ = scene(300, seed=12, dtype=torch.float64)
    with torch.no_grad():
        means[:10, 2] = -1.0  # behind the camera
        means[10:20, 0] = 6.0  # outside the view: the Jacobian's clamp is active
    viewmat = torch.eye(4, dtype=torch.float64)
    viewmat[:3, :3] = quat_to_rotmat(torch.tensor([[0.95, -0.1, 0.2, 0.1]]))[0].double()
    viewmat[:3, 3] = torch.tensor([0.2, 0.1, -0.3])
    k = K.double()
    ref = project(means, quats, scales, viewmat, k, WIDTH, HEIGHT)
    means2d, conics, radii, valid = FusedProjection.apply(
        means, quats, scales, viewmat, k, WIDTH, HEIGHT
    )
    torch.testing.assert_close(means2d, ref.means2d)
    torch.testing.assert_close(conics, ref.conics)
    assert torch.equal(radii, ref.radii) and torch.equal(valid, ref.valid)
    g = torch.Generator().manual_seed(0)
    v2, v3 = torch.randn(300, 2, generator=g).double(), torch.randn(300, 3, generator=g).double()
    expected = torch.autograd.grad(
        (ref.means2d * v2).sum() + (ref.conics * v3).sum(), [means, quats, scales]
    )
    got = torch.autograd.grad((means2d * v2).sum() + (conics * v3).sum(), [means, quats, scales])
    for a, b in zip(got, expected, strict=True):
        torch.testing.assert_close(a, b)


def test_camera_gradients_use_the_torch_projection():
    params = scene(50, seed=8)
    viewmat = VIEWMAT.clone().requires_grad_()
    r = rasterize(*params, viewmat, K, WIDTH, HEIGHT, backend="cpu")
    r.image.sum().backward()
    assert viewmat.grad is not None and viewmat.grad.abs().sum() > 0


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_spherical_harmonics_match_gsplat(degree: int):
    from gsplat.cuda._torch_impl import _spherical_harmonics

    g = torch.Generator().manual_seed(degree)
    dirs = torch.randn(50, 3, generator=g, dtype=torch.float64)
    coeffs = torch.randn(50, 16, 3, generator=g, dtype=torch.float64)
    expected = torch.clamp_min(_spherical_harmonics(degree, dirs, coeffs) + 0.5, 0.0)
    torch.testing.assert_close(spherical_harmonics(degree, dirs, coeffs), expected)


def test_bad_backends_are_refused():
    params = scene(5, seed=1)
    with pytest.raises(ValueError, match="unknown rasterizer backend"):
        rasterize(*params, VIEWMAT, K, WIDTH, HEIGHT, backend="vulkan")
    with pytest.raises(ValueError, match="needs CUDA tensors"):
        rasterize(*params, VIEWMAT, K, WIDTH, HEIGHT, backend="cuda")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU for gsplat")
@pytest.mark.parametrize("geometry_channels", [None, 3])
def test_cuda_backend_matches_cpu(geometry_channels: int | None):
    params = scene(300, seed=4)
    cpu, cpu_grads = render_and_grads(params, "cpu", geometry_channels, seed=4)
    cuda_params = [p.detach().cuda().requires_grad_() for p in params]
    for p in cuda_params:
        p.grad = None
    r = rasterize(
        *cuda_params,
        VIEWMAT.cuda(),
        K.cuda(),
        WIDTH,
        HEIGHT,
        BACKGROUND.cuda(),
        geometry_channels,
        backend="auto",
    )
    r.means2d.retain_grad()
    g = torch.Generator().manual_seed(4)
    weights = torch.rand(r.image.shape, generator=g).cuda()
    alpha_weights = torch.rand(r.alpha.shape, generator=g).cuda()
    ((r.image * weights).sum() + (r.alpha * alpha_weights).sum()).backward()
    torch.testing.assert_close(r.image.cpu(), cpu.image, atol=1e-3, rtol=0)
    torch.testing.assert_close(r.alpha.cpu(), cpu.alpha, atol=1e-3, rtol=0)
    assert torch.equal(r.radii.cpu() > 0, cpu.radii > 0)
    grads = [p.grad.cpu() for p in cuda_params] + [r.means2d.grad.cpu()]
    for name, a, b in zip(NAMES, grads, cpu_grads, strict=True):
        torch.testing.assert_close(a, b, atol=1e-2 * b.abs().max().item(), rtol=1e-2, msg=name)


def test_the_cutoff_tie_check_finds_the_known_tie():
    assert straddles_alpha_cutoff(scene(127, 3559))  # the case hypothesis once found
    assert not straddles_alpha_cutoff(scene(120, 3))
