"""Fit a Gaussian splat with fruit and bruise channels to frames, cameras and 2D masks.

The recipe is nerfstudio's splatfacto (3DGS) scaled to the run length, plus the paper's
two extra per-Gaussian logits:

    loss = 0.8 L1 + 0.2 D-SSIM                     on colour (geometry + colour move)
         + w_f BCE(rendered fruit,  fruit mask)     \\ rendered with the geometry
         + w_b BCE(rendered bruise, bruise mask)    /  detached: only the logits move
                                                       (bruise only on fruit pixels)

By default the splat is object-centric: pixels outside the (slightly dilated) fruit
mask are replaced by a random background colour each step, so the splat holds the fruit
and not the room; `object_only=False` reconstructs the whole scene as the paper did.
Training runs in a normalised frame (cameras about 1 unit from the fruit), so the
learning rates do not depend on the capture's units; the result is returned in the
input frame.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from scipy.ndimage import binary_dilation
from scipy.spatial import cKDTree
from tqdm import tqdm

from dexfruit.fruitsplat.cameras import Camera
from dexfruit.fruitsplat.errors import FruitSplatError
from dexfruit.fruitsplat.evaluate import psnr
from dexfruit.fruitsplat.rasterize.projection import quat_to_rotmat
from dexfruit.fruitsplat.render import render
from dexfruit.fruitsplat.splat import SH_C0, GaussianSplat


@dataclass(frozen=True)
class TrainConfig:
    """Splat training settings; the defaults are splatfacto's, `quick_config` is for CPUs."""

    steps: int = 10_000
    """Optimisation steps, one training view each (the paper: 10k)."""
    sh_degree: int = 3
    sh_every: int = 1000
    """Raise the active SH degree by one every this many steps (splatfacto)."""
    init_gaussians: int = 10_000
    """Gaussians seeded inside the fruit masks' visual hull."""
    max_gaussians: int = 300_000
    object_only: bool = True
    mask_dilation_px: int = 2
    """Object-only mode keeps this margin around the fruit mask in the colour target."""
    ssim_weight: float = 0.2
    fruit_weight: float = 0.2
    bruise_weight: float = 1.0
    bruise_init_prob: float = 0.1
    """Prior P(bruised) of a new Gaussian: most fruit surface is not bruised."""
    densify_start: int = 500
    densify_every: int = 100
    densify_stop: float = 0.5
    """Stop densifying at this share of the run (splatfacto: half)."""
    grad_threshold: float = 0.0002
    """Mean 2D positional gradient (NDC units) above which a Gaussian is split or cloned."""
    split_scale: float = 0.01
    """Gaussians larger than this share of the scene extent are split, smaller cloned."""
    split_bruise_edges: bool = True
    """Also split Gaussians on the edge of a bruise (fruit Gaussians with a neighbour of
    the other bruise label). Not in splatfacto: densification follows the colour gradient
    only, and the bruise channel cannot move the geometry (stop-grad), so a bruise on
    smooth-coloured fruit keeps Gaussians a few pixels wide and its rendered outline
    shrinks and blurs."""
    bruise_edge_px: float = 0.5
    """Bruise-edge Gaussians are split while their largest standard deviation exceeds
    this many pixels at the median camera distance."""
    prune_opacity: float = 0.005
    prune_scale: float = 0.1
    """Prune Gaussians larger than this share of the scene extent."""
    opacity_reset_every: int = 3000
    lr_means: float = 1.6e-4
    lr_means_final: float = 0.01
    """Final means learning rate as a share of `lr_means` (exponential decay)."""
    lr_sh_dc: float = 2.5e-3
    lr_sh_rest: float = 2.5e-3 / 20
    lr_opacity: float = 0.05
    lr_scales: float = 5e-3
    lr_quats: float = 1e-3
    lr_labels: float = 0.02
    """Learning rate of the fruit and bruise logits."""
    seed: int = 0
    backend: str = "auto"
    device: str = "cpu"
    profile: str = "default"

    def __post_init__(self) -> None:
        if self.steps < 1 or not 0 <= self.sh_degree <= 3:
            raise ValueError("need steps >= 1 and 0 <= sh_degree <= 3")
        try:  # a mistyped --device fails here, not after the frames and masks are made
            torch.device(self.device)
        except RuntimeError as err:
            raise ValueError(f"unknown torch device {self.device!r} (cpu or cuda)") from err

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def quick_config(**overrides: Any) -> TrainConfig:
    """A CPU setting: 2000 steps, SH degree 1, densification compressed to the run and at
    half the gradient threshold."""
    settings: dict[str, Any] = {
        "profile": "quick",
        "steps": 2000,
        "sh_degree": 1,
        "sh_every": 500,
        "init_gaussians": 6000,
        "max_gaussians": 30_000,
        "densify_start": 200,
        "densify_every": 100,
        "densify_stop": 0.6,
        "opacity_reset_every": 100_000,
        "lr_means": 4e-4,
        # Half splatfacto's threshold: a 5x shorter run densifies less, and finer Gaussians
        # trace bruise outlines (bench/fruitsplat_accuracy.py: bruise IoU 0.80 -> 0.81).
        "grad_threshold": 1e-4,
    }
    return TrainConfig(**(settings | overrides))


@dataclass
class View:
    """One training or evaluation frame: its camera, colour image and 2D masks."""

    camera: Camera
    image: np.ndarray
    """(H, W, 3) uint8, at the camera's resolution."""
    fruit: np.ndarray
    """(H, W) float32 in [0, 1]."""
    bruise: np.ndarray
    """(H, W) float32 in [0, 1]."""

    def __post_init__(self) -> None:
        shape = (self.camera.height, self.camera.width)
        for name in ("image", "fruit", "bruise"):
            if getattr(self, name).shape[:2] != shape:
                raise FruitSplatError(
                    f"{self.camera.name}: {name} is {getattr(self, name).shape[:2]} but the "
                    f"camera is {shape} (H, W); rescale the intrinsics or the frames"
                )


@dataclass
class TrainResult:
    splat: GaussianSplat
    """The trained splat, in the input cameras' frame and units."""
    background: np.ndarray
    """(3,) the backdrop colour estimated from the image borders, in [0, 1]."""
    history: list[dict[str, float]] = field(default_factory=list)


# --- scene frame --------------------------------------------------------------------------
def scene_frame(cameras: list[Camera]) -> tuple[np.ndarray, float]:
    """(centre, scale): the point all optical axes pass closest to, and the median camera
    distance from it. Dividing by `scale` puts the cameras ~1 unit from the object."""
    a = np.zeros((3, 3))
    b = np.zeros(3)
    origins = np.stack([c.c2w[:3, 3] for c in cameras])
    for cam in cameras:
        d = -cam.c2w[:3, 2]  # OpenGL cameras look down -z
        d = d / np.linalg.norm(d)
        p = np.eye(3) - np.outer(d, d)
        a += p
        b += p @ cam.c2w[:3, 3]
    centre = np.linalg.lstsq(a, b, rcond=None)[0]
    scale = float(np.median(np.linalg.norm(origins - centre, axis=1)))
    if not math.isfinite(scale) or scale <= 0:
        raise FruitSplatError("the cameras do not surround an object (degenerate poses)")
    return centre, scale


def normalised_viewmat(camera: Camera, centre: np.ndarray, scale: float) -> np.ndarray:
    """World->camera (OpenCV) for points expressed as (x - centre) / scale."""
    w2c = camera.viewmat().astype(np.float64).copy()
    w2c[:3, 3] = (w2c[:3, :3] @ centre + w2c[:3, 3]) / scale
    return w2c


def background_colour(views: list[View]) -> np.ndarray:
    """Median colour of the image borders: the backdrop of a turntable/handheld capture."""
    border = np.concatenate(
        [np.concatenate([v.image[0], v.image[-1], v.image[:, 0], v.image[:, -1]]) for v in views]
    )
    return np.median(border, axis=0).astype(np.float32) / 255.0


# --- initialisation -----------------------------------------------------------------------
def _project(points: np.ndarray, viewmat: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, ...]:
    cam = points @ viewmat[:3, :3].T + viewmat[:3, 3]
    z = cam[:, 2]
    uv = cam[:, :2] / np.maximum(z[:, None], 1e-9) @ k[:2, :2].T + k[:2, 2]
    return uv, z


def visual_hull_points(
    views: list[View], viewmats: list[np.ndarray], n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Points (normalised frame) inside the fruit mask of >= 90% of the views (a point
    outside a frame counts as outside: the fruit is fully in view), and their mean colour.

    Space carving: a cheap, robust seed for an object-centric splat (no SfM points needed).
    """
    step = max(1, len(views) // 16)  # 16 spread-out views carve as well as all of them
    views, viewmats = views[::step], viewmats[::step]
    allowed_misses = len(views) - math.ceil(0.9 * len(views))
    kept, colours = [], []
    for _ in range(20):
        cand = rng.uniform(-0.6, 0.6, size=(20 * n, 3))
        misses = np.zeros(len(cand), dtype=np.int64)
        colour_sum = np.zeros((len(cand), 3))
        alive = np.arange(len(cand))  # candidates not yet outside too many masks
        for view, vm in zip(views, viewmats, strict=True):
            uv, z = _project(cand[alive], vm, view.camera.K)
            h, w = view.fruit.shape
            px = np.floor(uv).astype(np.int64)
            in_frame = (z > 0) & (px[:, 0] >= 0) & (px[:, 0] < w) & (px[:, 1] >= 0)
            in_frame &= px[:, 1] < h
            x, y = np.clip(px[:, 0], 0, w - 1), np.clip(px[:, 1], 0, h - 1)
            misses[alive] += ~(in_frame & (view.fruit[y, x] > 0.5))
            colour_sum[alive] += view.image[y, x] / 255.0
            # Most of the cube is far from the fruit: drop a candidate as soon as it cannot
            # reach the vote any more, instead of projecting it into every view.
            alive = alive[misses[alive] <= allowed_misses]
        kept.append(cand[alive])
        colours.append(colour_sum[alive] / len(views))
        if sum(len(k) for k in kept) >= n:
            break
    points, colour = np.concatenate(kept)[:n], np.concatenate(colours)[:n]
    if len(points) < 10:
        raise FruitSplatError(
            "the fruit masks share no common volume: the poses and masks disagree "
            "(wrong poses, or masks of different objects)"
        )
    return points, colour


def initial_splat(points: np.ndarray, colours: np.ndarray, config: TrainConfig) -> GaussianSplat:
    """Isotropic Gaussians at `points`, sized by their 3 nearest neighbours (3DGS)."""
    dist, _ = cKDTree(points).query(points, k=4)
    scale = np.sqrt(np.mean(dist[:, 1:] ** 2, axis=1)).clip(1e-4, None)
    n = len(points)
    sh = torch.zeros(n, (config.sh_degree + 1) ** 2, 3)
    sh[:, 0] = (torch.as_tensor(colours, dtype=torch.float32) - 0.5) / SH_C0
    quats = torch.zeros(n, 4)
    quats[:, 0] = 1.0
    logit = math.log(config.bruise_init_prob / (1 - config.bruise_init_prob))
    return GaussianSplat(
        means=torch.as_tensor(points, dtype=torch.float32),
        quats=quats,
        log_scales=torch.as_tensor(np.log(scale), dtype=torch.float32)[:, None].repeat(1, 3),
        opacity_logits=torch.full((n,), math.log(0.1 / 0.9)),
        sh=sh,
        fruit_logits=torch.zeros(n),
        bruise_logits=torch.full((n,), logit),
    )


# --- losses -------------------------------------------------------------------------------
def _blur_matrix(size: int, g: torch.Tensor) -> torch.Tensor:
    """(size - w + 1, size) banded matrix: row i holds the window over pixels i..i+w-1."""
    window = len(g)
    rows = torch.arange(size - window + 1, device=g.device)
    m = g.new_zeros(size - window + 1, size)
    m[rows[:, None], rows[:, None] + torch.arange(window, device=g.device)] = g
    return m


def ssim(x: torch.Tensor, y: torch.Tensor, window: int = 11, sigma: float = 1.5) -> torch.Tensor:
    """Mean SSIM of two (H, W, C) images in [0, 1], Gaussian window (as 3DGS).

    The five local statistics are blurred together as two banded matrix products (the
    separable Gaussian): far cheaper on a CPU than depthwise 2-D convolutions. Only
    windows inside the image count (no zero padding at the borders).
    """
    coords = torch.arange(window, dtype=x.dtype, device=x.device) - window // 2
    g = torch.exp(-(coords**2) / (2 * sigma**2))
    g = g / g.sum()
    a, b = x.permute(2, 0, 1), y.permute(2, 0, 1)
    stats = torch.cat([a, b, a * a, b * b, a * b])
    blur_h, blur_w = _blur_matrix(x.shape[0], g), _blur_matrix(x.shape[1], g)
    blurred = blur_h @ stats @ blur_w.T
    mu_a, mu_b, aa, bb, ab = blurred.split(a.shape[0])
    var_a, var_b, cov = aa - mu_a**2, bb - mu_b**2, ab - mu_a * mu_b
    c1, c2 = 0.01**2, 0.03**2
    num = (2 * mu_a * mu_b + c1) * (2 * cov + c2)
    den = (mu_a**2 + mu_b**2 + c1) * (var_a + var_b + c2)
    return (num / den).mean()


# --- the optimisation state ---------------------------------------------------------------
_GROUPS = (
    "means",
    "quats",
    "log_scales",
    "opacity_logits",
    "sh_dc",
    "sh_rest",
    "fruit_logits",
    "bruise_logits",
)


class _Trainable:
    """The splat as optimiser parameters, with the Adam-state surgery that 3DGS's
    densification needs (new Gaussians start with zero moments, pruned ones drop theirs)."""

    def __init__(self, splat: GaussianSplat, config: TrainConfig, device: torch.device) -> None:
        tensors = {
            "means": splat.means,
            "quats": splat.quats,
            "log_scales": splat.log_scales,
            "opacity_logits": splat.opacity_logits,
            "sh_dc": splat.sh[:, :1],
            "sh_rest": splat.sh[:, 1:],
            "fruit_logits": splat.fruit_logits,
            "bruise_logits": splat.bruise_logits,
        }
        lrs = {
            "means": config.lr_means,
            "quats": config.lr_quats,
            "log_scales": config.lr_scales,
            "opacity_logits": config.lr_opacity,
            "sh_dc": config.lr_sh_dc,
            "sh_rest": config.lr_sh_rest,
            "fruit_logits": config.lr_labels,
            "bruise_logits": config.lr_labels,
        }
        self.params = {
            k: torch.nn.Parameter(v.detach().to(device).contiguous()) for k, v in tensors.items()
        }
        self.optimizer = torch.optim.Adam(
            [{"params": [self.params[k]], "lr": lrs[k], "name": k} for k in _GROUPS], eps=1e-15
        )

    def __len__(self) -> int:
        return self.params["means"].shape[0]

    def splat(self) -> GaussianSplat:
        p = self.params
        return GaussianSplat(
            means=p["means"],
            quats=p["quats"],
            log_scales=p["log_scales"],
            opacity_logits=p["opacity_logits"],
            sh=torch.cat([p["sh_dc"], p["sh_rest"]], dim=1),
            fruit_logits=p["fruit_logits"],
            bruise_logits=p["bruise_logits"],
        )

    def set_lr(self, name: str, lr: float) -> None:
        for group in self.optimizer.param_groups:
            if group["name"] == name:
                group["lr"] = lr

    def _rebuild(self, new: dict[str, torch.Tensor], keep: torch.Tensor, n_added: int) -> None:
        """Replace every parameter by `new[name]` = old[keep] ++ n_added rows."""
        for group in self.optimizer.param_groups:
            name = group["name"]
            old = group["params"][0]
            param = torch.nn.Parameter(new[name].contiguous())
            state = self.optimizer.state.pop(old, None)
            if state is not None:
                for key in ("exp_avg", "exp_avg_sq"):
                    moment = state[key][keep]
                    pad = torch.zeros((n_added, *moment.shape[1:]), device=moment.device)
                    state[key] = torch.cat([moment, pad])
                self.optimizer.state[param] = state
            group["params"] = [param]
            self.params[name] = param

    def grow_and_prune(self, clone: torch.Tensor, split: torch.Tensor, prune: torch.Tensor) -> None:
        """Clone small, split large high-gradient Gaussians (2 samples, scales / 1.6), prune."""
        p = {k: v.detach() for k, v in self.params.items()}
        scales = p["log_scales"][split].exp()
        samples = torch.randn(2, len(scales), 3, device=scales.device) * scales
        offsets = torch.einsum("nij,snj->sni", quat_to_rotmat(p["quats"][split]), samples)
        added: dict[str, list[torch.Tensor]] = {k: [v[clone]] for k, v in p.items()}
        for name, value in p.items():
            if name == "means":
                added[name].append((value[split][None] + offsets).flatten(0, 1))
            elif name == "log_scales":
                added[name].append((value[split] - math.log(1.6)).repeat(2, 1))
            else:
                added[name].append(value[split].repeat(2, *([1] * (value.dim() - 1))))
        keep = ~(prune | split)
        new = {k: torch.cat([p[k][keep], *added[k]]) for k in p}
        n_added = new["means"].shape[0] - int(keep.sum())
        self._rebuild(new, keep, n_added)

    def reset_opacity(self, value: float) -> None:
        """Cap every opacity at `value` (3DGS's periodic reset) and zero its Adam moments."""
        param = self.params["opacity_logits"]
        with torch.no_grad():
            param.clamp_(max=math.log(value / (1 - value)))
        state = self.optimizer.state.get(param)
        if state:
            state["exp_avg"].zero_()
            state["exp_avg_sq"].zero_()


def keep_mask(view: View, config: TrainConfig) -> np.ndarray:
    """(H, W) bool: the pixels whose colour is a target (object-only: the dilated fruit
    mask; the rest shows the background). Training and evaluation share it."""
    if not config.object_only:
        return np.ones(view.fruit.shape, dtype=bool)
    return binary_dilation(view.fruit > 0.5, iterations=max(config.mask_dilation_px, 0))


def _targets(view: View, config: TrainConfig) -> dict[str, np.ndarray]:
    """Colour target (fruit kept, the rest marked for background), fruit and bruise masks."""
    keep = keep_mask(view, config)
    return {
        "image": view.image.astype(np.float32) / 255.0,
        "keep": keep.astype(np.float32),
        "fruit": view.fruit.astype(np.float32),
        "bruise": view.bruise.astype(np.float32),
    }


def colour_target(targets: dict[str, torch.Tensor], background: torch.Tensor) -> torch.Tensor:
    keep = targets["keep"][..., None]
    return targets["image"] * keep + background * (1 - keep)


def train_splat(
    views: list[View],
    config: TrainConfig | None = None,
    progress: bool = True,
    scene_points: tuple[np.ndarray, np.ndarray] | None = None,
) -> TrainResult:
    """Fit a splat to `views` (cameras + images + fruit/bruise masks).

    The fruit is seeded from its masks' visual hull. With `object_only=False` the rest of
    the scene is seeded from `scene_points` ((M, 3) points, (M, 3) uint8 colours in the
    cameras' frame, e.g. SfM's), or without them from random points around the fruit.
    """
    config = config or TrainConfig()
    if len(views) < 3:
        raise FruitSplatError(f"need at least 3 training views, got {len(views)}")
    device = torch.device(config.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise FruitSplatError("--device cuda was asked for, but torch sees no CUDA GPU here")
    rng = np.random.default_rng(config.seed)
    torch.manual_seed(config.seed)
    centre, scale = scene_frame([v.camera for v in views])
    viewmats_np = [normalised_viewmat(v.camera, centre, scale) for v in views]
    points, colours = visual_hull_points(views, viewmats_np, config.init_gaussians, rng)
    if not config.object_only:
        if scene_points is not None and len(scene_points[0]):
            extra = (np.asarray(scene_points[0]) - centre) / scale
            extra_colours = np.asarray(scene_points[1], dtype=np.float64) / 255.0
        else:
            direction = rng.normal(size=(config.init_gaussians, 3))
            direction /= np.linalg.norm(direction, axis=1, keepdims=True)
            extra = direction * rng.uniform(0.0, 1.5, size=(config.init_gaussians, 1)) ** 0.5
            extra_colours = rng.uniform(size=(config.init_gaussians, 3))
        points = np.concatenate([points, extra])
        colours = np.concatenate([colours, extra_colours])
    state = _Trainable(initial_splat(points, colours, config), config, device)
    backdrop = background_colour(views)

    def tensor(a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(a, dtype=torch.float32, device=device)

    data = [{k: tensor(v) for k, v in _targets(view, config).items()} for view in views]
    viewmats = [tensor(vm) for vm in viewmats_np]
    ks = [tensor(v.camera.K) for v in views]
    extent = 0.5  # the normalised object's radius is well under half the camera distance
    pixel_size = pixel_footprint(viewmats_np, [v.camera for v in views])
    grad_sum = torch.zeros(len(state), device=device)
    grad_count = torch.zeros(len(state), device=device)
    stop_densify = int(config.densify_stop * config.steps)
    history: list[dict[str, float]] = []
    bar = tqdm(range(config.steps), desc="splat", unit="step", disable=not progress)
    for step in bar:
        frac = step / max(config.steps - 1, 1)
        state.set_lr("means", config.lr_means * config.lr_means_final**frac)
        i = int(rng.integers(len(views)))
        cam = views[i].camera
        bg = torch.rand(3, device=device) if config.object_only else tensor(backdrop)
        degree = min(step // config.sh_every, config.sh_degree)
        image, out = render(
            state.splat(), viewmats[i], ks[i], cam.width, cam.height, bg, degree, config.backend
        )
        out.means2d.retain_grad()
        target = colour_target(data[i], bg)
        rgb = image[..., :3]
        colour_loss = (1 - config.ssim_weight) * (rgb - target).abs().mean()
        colour_loss = colour_loss + config.ssim_weight * (1 - ssim(rgb, target))
        fruit_pred = image[..., 3].clamp(1e-4, 1 - 1e-4)
        bruise_pred = image[..., 4].clamp(1e-4, 1 - 1e-4)
        fruit_loss = F.binary_cross_entropy(fruit_pred, data[i]["fruit"])
        on_fruit = (data[i]["fruit"] > 0.5).float()
        bruise_bce = F.binary_cross_entropy(bruise_pred, data[i]["bruise"], reduction="none")
        bruise_loss = (bruise_bce * on_fruit).sum() / on_fruit.sum().clamp(min=1.0)
        loss = colour_loss + config.fruit_weight * fruit_loss + config.bruise_weight * bruise_loss
        if not torch.isfinite(loss):
            raise FruitSplatError(f"the splat loss became {loss.item()} at step {step}")
        state.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        state.optimizer.step()
        with torch.no_grad():
            visible = out.radii > 0
            g = out.means2d.grad
            if g is not None:
                g = g * torch.tensor([cam.width / 2, cam.height / 2], device=device)
                grad_sum[visible] += g[visible].norm(dim=-1)
                grad_count[visible] += 1
            if config.densify_start <= step < stop_densify and step % config.densify_every == 0:
                _densify(state, grad_sum / grad_count.clamp(min=1), config, extent, pixel_size)
                grad_sum = torch.zeros(len(state), device=device)
                grad_count = torch.zeros(len(state), device=device)
            if step > 0 and step % config.opacity_reset_every == 0 and step < stop_densify:
                state.reset_opacity(0.01)
        if step % 25 == 0 or step == config.steps - 1:
            record = {
                "step": step,
                "loss": loss.item(),
                "psnr": psnr(rgb.detach().cpu().numpy(), target.cpu().numpy()),
                "fruit_bce": fruit_loss.item(),
                "bruise_bce": bruise_loss.item(),
                "n_gaussians": len(state),
            }
            history.append(record)
            bar.set_postfix(psnr=f"{record['psnr']:.1f}", n=len(state))
    return TrainResult(
        splat=_to_input_frame(state.splat(), centre, scale), background=backdrop, history=history
    )


def pixel_footprint(viewmats: list[np.ndarray], cameras: list[Camera]) -> float:
    """Width of one pixel at the median camera distance, in the viewmats' units."""
    distances = [np.linalg.norm(vm[:3, :3].T @ vm[:3, 3]) for vm in viewmats]
    return float(np.median(distances) / np.median([c.K[0, 0] for c in cameras]))


def bruise_edges(
    means: torch.Tensor, fruit_prob: torch.Tensor, bruise_prob: torch.Tensor, neighbours: int = 8
) -> torch.Tensor:
    """(N,) bool: fruit Gaussians among whose nearest fruit neighbours both bruise labels
    (P > 0.5 and <= 0.5) occur, i.e. the Gaussians along the outline of a bruise."""
    edge = torch.zeros(len(means), dtype=torch.bool, device=means.device)
    on_fruit = torch.nonzero(fruit_prob > 0.5).squeeze(1)
    if len(on_fruit) <= neighbours:
        return edge
    points = means[on_fruit].cpu().numpy()
    _, nearest = cKDTree(points).query(points, k=neighbours + 1)  # itself included
    bruised = (bruise_prob[on_fruit] > 0.5).cpu().numpy()[nearest]
    mixed = bruised.any(axis=1) & ~bruised.all(axis=1)
    edge[on_fruit[torch.as_tensor(mixed, device=means.device)]] = True
    return edge


def _densify(
    state: _Trainable, grads: torch.Tensor, config: TrainConfig, extent: float, pixel_size: float
) -> None:
    p = state.params
    max_scale = p["log_scales"].detach().exp().max(dim=-1).values
    opacity = torch.sigmoid(p["opacity_logits"].detach())
    score = grads.clone()
    edge = torch.zeros_like(grads, dtype=torch.bool)
    if config.split_bruise_edges:
        edge = bruise_edges(
            p["means"].detach(),
            torch.sigmoid(p["fruit_logits"].detach()),
            torch.sigmoid(p["bruise_logits"].detach()),
        )
        edge &= max_scale > config.bruise_edge_px * pixel_size
        score[edge] = torch.inf  # before the colour candidates when room is short
    high = score > config.grad_threshold
    room = config.max_gaussians - len(state)
    if room <= 0:
        high[:] = False
    elif int(high.sum()) > room // 2:
        top = torch.topk(score, room // 2).indices
        high = torch.zeros_like(high)
        high[top] = True
    small = (max_scale <= config.split_scale * extent) & ~edge  # edges always split: finer
    prune = (opacity < config.prune_opacity) | (max_scale > config.prune_scale * extent)
    state.grow_and_prune(clone=high & small, split=high & ~small, prune=prune & ~high)


def _to_input_frame(splat: GaussianSplat, centre: np.ndarray, scale: float) -> GaussianSplat:
    detached = splat.detach()
    return replace(
        detached,
        means=detached.means * scale + torch.as_tensor(centre, dtype=torch.float32),
        log_scales=detached.log_scales + math.log(scale),
    )
