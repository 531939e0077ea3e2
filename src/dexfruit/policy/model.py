"""DexFruit's diffusion policy: ResNet encoders, a FiLM-conditioned 1-D U-Net, DDIM.

The noise network is a compact re-implementation of Diffusion Policy's ConditionalUnet1D
(Chi et al., RSS 2023, arXiv:2303.04137): residual 1-D conv blocks whose activations are
scaled and shifted (FiLM, Perez et al. 2018) by a linear map of Mish(concat(step
embedding, global condition)). We keep that linear map as two layers, one on the step
embedding and one on the global condition, which is the same function; it lets inference
compute the condition part once per chunk instead of at every denoising step (the
condition part holds ~46 M of the paper model's ~107 M U-Net weights).
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Mapping

import timm
import torch
import torch.nn.functional as F
from diffusers import DDIMScheduler
from timm.layers import AttentionPool2d
from torch import nn

from dexfruit.policy.config import N_TACTILE, PolicyConfig
from dexfruit.policy.normalizer import MinMaxNormalizer
from dexfruit.privileged import FRUIT_STATE_DIM
from dexfruit.rotations import POSE_DIM

ACTION_GROUPS = {"position": slice(0, 3), "rotation": slice(3, 9), "gripper": slice(9, 10)}
"""Slices of the 10-D action for the split error metrics."""
ROTATION_DIMS = tuple(range(ACTION_GROUPS["rotation"].start, ACTION_GROUPS["rotation"].stop))
"""6-D rotation entries of pose and action: unit scale already, so never min/max scaled."""


def group_norm(num_channels: int, **kwargs: object) -> nn.GroupNorm:
    """GroupNorm with channels/16 groups: BatchNorm statistics do not mix with EMA weights."""
    return nn.GroupNorm(max(1, num_channels // 16), num_channels, **kwargs)


class ImageEncoder(nn.Module):
    """timm ResNet cut at stride 32, then multi-head attention pooling to one vector."""

    def __init__(self, config: PolicyConfig, name: str, in_chans: int) -> None:
        super().__init__()
        width = config.encoder_width
        # Narrow ResNets (cpu profile): every stage and the stem scaled from width 64.
        sizes: dict[str, object] = {}
        if width != 64:
            sizes = {"channels": tuple(width * 2**i for i in range(4)), "stem_width": width}
        self.backbone = timm.create_model(
            name,
            pretrained=False,
            num_classes=0,
            global_pool="",
            in_chans=in_chans,
            norm_layer=group_norm,
            **sizes,
        )
        self.pool = AttentionPool2d(
            self.backbone.num_features,
            feat_size=config.image_size // 32,
            out_features=config.feature_dim,
            num_heads=config.pool_heads,
        )

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(N, C, S, S) in [-1, 1] -> (N, feature_dim)."""
        return self.pool(self.backbone.forward_features(images))


def log_energy(energy: torch.Tensor, tau: float) -> torch.Tensor:
    """log(E / tau): 0 at the contact threshold, about -3 untouched and +2 squeezing."""
    return torch.log(energy / tau + 1e-3)


class LearnedGate(nn.Module):
    """Weight in (0, 1) on the wrist features from both sensors' log contact energy."""

    def __init__(self, tau: float, hidden: int = 16) -> None:
        super().__init__()
        self.tau = tau
        self.net = nn.Sequential(nn.Linear(N_TACTILE, hidden), nn.Mish(), nn.Linear(hidden, 1))

    def forward(self, energy: torch.Tensor) -> torch.Tensor:
        """(..., 2) energies -> (..., 1) gate."""
        return torch.sigmoid(self.net(log_energy(energy, self.tau)))


class Augmenter(nn.Module):
    """Training-time augmentation on [-1, 1] image batches, one draw per image.

    Random 95% crop resized back and +-5 degree rotation as one affine warp (all images);
    colour jitter (brightness, contrast, saturation, hue) for the wrist image only. Works
    in [0, 1] so a blanked (black) wrist image stays exactly black. At evaluation
    `centre` takes the same 95% crop from the middle (Diffusion Policy's centre crop), so
    the network sees images at the scale it was trained on.
    """

    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        self.crop = config.crop_ratio
        self.rotation = math.radians(config.rotation_deg)
        self.jitter = config.color_jitter

    def _uniform(self, n: int, low: float, high: float, like: torch.Tensor) -> torch.Tensor:
        return torch.empty(n, device=like.device).uniform_(low, high)

    def forward(self, images: torch.Tensor, colour: bool) -> torch.Tensor:
        x = (images + 1) / 2
        n = x.shape[0]
        angle = self._uniform(n, -self.rotation, self.rotation, x)
        shift = 1 - self.crop
        tx, ty = (self._uniform(n, -shift, shift, x) for _ in range(2))
        cos, sin = torch.cos(angle) * self.crop, torch.sin(angle) * self.crop
        theta = torch.stack([cos, -sin, tx, sin, cos, ty], dim=1).view(n, 2, 3)
        x = self._warp(x, theta)
        if colour:
            x = self._colour_jitter(x)
        return x * 2 - 1

    def centre(self, images: torch.Tensor) -> torch.Tensor:
        """The middle crop of the training crop's size, resized back (no randomness)."""
        x = (images + 1) / 2
        theta = torch.tensor(
            [[self.crop, 0.0, 0.0], [0.0, self.crop, 0.0]], dtype=x.dtype, device=x.device
        )
        return self._warp(x, theta.expand(x.shape[0], 2, 3)) * 2 - 1

    @staticmethod
    def _warp(x: torch.Tensor, theta: torch.Tensor) -> torch.Tensor:
        grid = F.affine_grid(theta, list(x.shape), align_corners=False)
        return F.grid_sample(x, grid, mode="bilinear", padding_mode="border", align_corners=False)

    def _colour_jitter(self, x: torch.Tensor) -> torch.Tensor:
        brightness, contrast, saturation, hue = self.jitter
        n = x.shape[0]
        shape = (n, 1, 1, 1)
        x = x * self._uniform(n, 1 - brightness, 1 + brightness, x).view(shape)
        grey = (0.299 * x[:, 0] + 0.587 * x[:, 1] + 0.114 * x[:, 2]).unsqueeze(1)
        c = self._uniform(n, 1 - contrast, 1 + contrast, x).view(shape)
        x = (x - grey.mean(dim=(2, 3), keepdim=True)) * c + grey.mean(dim=(2, 3), keepdim=True)
        grey = (0.299 * x[:, 0] + 0.587 * x[:, 1] + 0.114 * x[:, 2]).unsqueeze(1)
        s = self._uniform(n, 1 - saturation, 1 + saturation, x).view(shape)
        x = (x - grey) * s + grey
        # Hue: rotate the chroma plane of YIQ (cheap, per image, keeps black black).
        phi = self._uniform(n, -hue, hue, x) * 2 * math.pi
        yiq = torch.tensor(
            [[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]],
            device=x.device,
        )
        y = torch.einsum("ij,njhw->nihw", yiq, x)
        cos, sin = torch.cos(phi).view(n, 1, 1), torch.sin(phi).view(n, 1, 1)
        i, q = y[:, 1] * cos - y[:, 2] * sin, y[:, 1] * sin + y[:, 2] * cos
        y = torch.stack([y[:, 0], i, q], dim=1)
        x = torch.einsum("ij,njhw->nihw", torch.linalg.inv(yiq), y)
        return x.clamp(0, 1)


# -- noise network (after Diffusion Policy's ConditionalUnet1D) ---------------------------


class SinusoidalStepEmbedding(nn.Module):
    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, steps: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(torch.arange(half, device=steps.device) * (-math.log(10000) / (half - 1)))
        angles = steps.float()[:, None] * freqs[None]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


MKL_PACKED_GEMM = torch.backends.mkl.is_available() and hasattr(torch.ops.mkl, "_mkl_linear")
"""MKL's packed GEMM (the op that torch.compile's CPU weight freezing emits) is in this torch."""

PackedWeights = dict[int, tuple[tuple[int, int], torch.Tensor]]
"""Row count -> ((weight address, weight version), MKL-packed weight)."""
_packed_weights: weakref.WeakKeyDictionary[nn.Module, PackedWeights] = weakref.WeakKeyDictionary()


def packed_linear(module: nn.Module, x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``x @ weight.T + module.bias`` for gradient-free CPU calls, with a pre-packed weight.

    At 4-32 rows (a batch-1 U-Net step) MKL's GEMM spends much of its time packing the
    weight on every call; packing once per (module, row count) and reusing it cut the
    paper U-Net's step from 23-25 to 18-19 ms on a 2-core Xeon (`bench/policy_inference.py`,
    BENCHMARKS.md), with the same result as ``F.linear``. The cache follows the weight's
    address and version counter, so a ``load_state_dict``, an optimiser step, an EMA update
    or a ``.data`` swap repacks instead of going stale. It holds one packed copy per row
    count (+245 MB for the paper U-Net). Elsewhere (no MKL, autograd, GPU) it is a plain
    ``addmm``.
    """
    bias = module.bias
    if (
        not MKL_PACKED_GEMM
        or torch.is_grad_enabled()
        or x.device.type != "cpu"
        or x.dtype != torch.float32
    ):
        # (Cout, Cin) @ (Cin, rows) splits over threads where (rows, Cin) @ (Cin, Cout) does
        # not (1.2 vs 2.2 ms on a 1024-channel layer with 2 threads on a 2-core EPYC).
        return torch.addmm(bias[:, None], weight, x.T).T
    rows = x.shape[0]
    cache = _packed_weights.setdefault(module, {})
    version = (module.weight.data_ptr(), module.weight._version)
    entry = cache.get(rows)
    if entry is None or entry[0] != version:
        entry = (version, torch.ops.mkl._mkl_reorder_linear_weight(weight, rows))
        cache[rows] = entry
    return torch.ops.mkl._mkl_linear(x, entry[1], weight, bias, rows)


def conv1d(conv: nn.Conv1d, x: torch.Tensor, fast: bool) -> torch.Tensor:
    """``conv(x)``; fast: im2col + one `packed_linear` with the weight as it is stored.

    At batch 1 and lengths 4-16 PyTorch's CPU Conv1d is slow on both of the CPUs we
    measured (the slow im2col path on an EPYC, a oneDNN call on a Xeon); one GEMM is faster.
    """
    if not fast:
        return conv(x)
    (k,), (stride,), (pad,) = conv.kernel_size, conv.stride, conv.padding
    cols = F.pad(x, (pad, pad)).unfold(2, k, stride)  # (B, Cin, Lout, K)
    batch, cin, length, _ = cols.shape
    cols = cols.permute(0, 2, 1, 3).reshape(batch * length, cin * k)
    out = packed_linear(conv, cols, conv.weight.view(conv.out_channels, cin * k))
    return out.view(batch, length, -1).transpose(1, 2)


def conv_transpose1d(conv: nn.ConvTranspose1d, x: torch.Tensor, fast: bool) -> torch.Tensor:
    """``conv(x)``; fast: one matmul then overlap-add with ``fold`` (slow path otherwise)."""
    if not fast:
        return conv(x)
    (k,), (stride,), (pad,) = conv.kernel_size, conv.stride, conv.padding
    batch, cin, length = x.shape
    cols = x.transpose(1, 2).reshape(batch * length, cin) @ conv.weight.view(cin, -1)
    cols = cols.view(batch, length, -1).transpose(1, 2)  # (B, Cout * K, L)
    out_length = (length - 1) * stride - 2 * pad + k
    out = F.fold(cols, (1, out_length), (1, k), padding=(0, pad), stride=(1, stride))
    return out.squeeze(2) + conv.bias[:, None]


class ConvBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish (Diffusion Policy's Conv1dBlock)."""

    def __init__(self, cin: int, cout: int, kernel: int, groups: int) -> None:
        super().__init__()
        self.conv = nn.Conv1d(cin, cout, kernel, padding=kernel // 2)
        self.norm = nn.GroupNorm(groups, cout)

    def forward(self, x: torch.Tensor, fast: bool = False) -> torch.Tensor:
        return F.mish(self.norm(conv1d(self.conv, x, fast)))


class FiLMResBlock(nn.Module):
    """Two conv blocks; the first one's output is scaled and shifted by the condition."""

    def __init__(
        self, cin: int, cout: int, step_dim: int, cond_dim: int, kernel: int, groups: int
    ) -> None:
        super().__init__()
        self.cout = cout
        self.conv1 = ConvBlock(cin, cout, kernel, groups)
        self.conv2 = ConvBlock(cout, cout, kernel, groups)
        # One Linear(step_dim + cond_dim, 2 * cout) in DP, split in two (same function).
        self.film_step = nn.Linear(step_dim, 2 * cout, bias=False)
        self.film_cond = nn.Linear(cond_dim, 2 * cout)
        bound = 1 / math.sqrt(step_dim + cond_dim)  # the initialisation of the single layer
        for weight in (self.film_step.weight, self.film_cond.weight, self.film_cond.bias):
            nn.init.uniform_(weight, -bound, bound)
        self.residual = nn.Conv1d(cin, cout, 1) if cin != cout else None

    def film(self, step_mish: torch.Tensor, cond_mish: torch.Tensor) -> torch.Tensor:
        """(B, 2 * cout) FiLM parameters from Mish'ed step embedding and condition."""
        return self.film_step(step_mish) + self.film_cond(cond_mish)

    def forward(self, x: torch.Tensor, film: torch.Tensor, fast: bool = False) -> torch.Tensor:
        out = self.conv1(x, fast)
        scale, bias = film.view(-1, 2, self.cout, 1).unbind(1)
        out = self.conv2(scale * out + bias, fast)
        return out + (x if self.residual is None else conv1d(self.residual, x, fast))


class ConditionalUnet1D(nn.Module):
    """eps_theta(noisy actions (B, horizon, 10), step, global condition) -> (B, horizon, 10)."""

    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        dsed, k, g = config.step_embed_dim, config.kernel_size, config.n_groups
        cond = config.global_cond_dim
        dims = [POSE_DIM, *config.down_dims]
        self.step_encoder = nn.Sequential(
            SinusoidalStepEmbedding(dsed),
            nn.Linear(dsed, dsed * 4),
            nn.Mish(),
            nn.Linear(dsed * 4, dsed),
        )

        def block(cin: int, cout: int) -> FiLMResBlock:
            return FiLMResBlock(cin, cout, dsed, cond, k, g)

        pairs = list(zip(dims[:-1], dims[1:], strict=True))
        self.down = nn.ModuleList(nn.ModuleList([block(i, o), block(o, o)]) for i, o in pairs)
        # Stride-2 downsampling after every level but the last (Diffusion Policy's layout).
        self.downsample = nn.ModuleList(nn.Conv1d(o, o, 3, 2, 1) for _, o in pairs[:-1])
        mid = dims[-1]
        self.mid = nn.ModuleList([block(mid, mid), block(mid, mid)])
        ups = list(reversed(pairs[1:]))
        self.up = nn.ModuleList(nn.ModuleList([block(o * 2, i), block(i, i)]) for i, o in ups)
        self.upsample = nn.ModuleList(nn.ConvTranspose1d(i, i, 4, 2, 1) for i, _ in ups)
        start = config.down_dims[0]
        self.final_block = ConvBlock(start, start, k, g)
        self.final_conv = nn.Conv1d(start, POSE_DIM, 1)

    def blocks(self) -> list[FiLMResBlock]:
        """Every FiLM block in forward order."""
        return [b for level in (*self.down, self.mid, *self.up) for b in level]

    def film_step_terms(self, timesteps: torch.Tensor) -> list[torch.Tensor]:
        """Step part of every block's FiLM for (K,) timesteps: list of (K, 2 * cout)."""
        step = F.mish(self.step_encoder(timesteps))
        return [b.film_step(step) for b in self.blocks()]

    def film_cond_terms(self, global_cond: torch.Tensor) -> list[torch.Tensor]:
        """Condition part (with bias) of every block's FiLM: list of (B, 2 * cout)."""
        cond = F.mish(global_cond)
        return [b.film_cond(cond) for b in self.blocks()]

    def forward_film(
        self, sample: torch.Tensor, films: list[torch.Tensor], fast: bool = False
    ) -> torch.Tensor:
        """Noise prediction given every block's FiLM parameters (in `blocks` order)."""
        x = sample.transpose(1, 2)
        film = iter(films)
        skips = []
        for i, (first, second) in enumerate(self.down):
            x = second(first(x, next(film), fast), next(film), fast)
            skips.append(x)
            if i < len(self.downsample):
                x = conv1d(self.downsample[i], x, fast)
        for block in self.mid:
            x = block(x, next(film), fast)
        for (first, second), upsample in zip(self.up, self.upsample, strict=True):
            x = torch.cat([x, skips.pop()], dim=1)
            x = second(first(x, next(film), fast), next(film), fast)
            x = conv_transpose1d(upsample, x, fast)
        x = conv1d(self.final_conv, self.final_block(x, fast), fast)
        return x.transpose(1, 2)

    def forward(
        self, sample: torch.Tensor, timesteps: torch.Tensor, global_cond: torch.Tensor
    ) -> torch.Tensor:
        """The straightforward path: every block's FiLM recomputed from scratch."""
        if timesteps.ndim == 0:
            timesteps = timesteps.expand(sample.shape[0])
        step = F.mish(self.step_encoder(timesteps))
        cond = F.mish(global_cond)
        return self.forward_film(sample, [b.film(step, cond) for b in self.blocks()])


def make_scheduler(config: PolicyConfig) -> DDIMScheduler:
    return DDIMScheduler(
        num_train_timesteps=config.num_train_timesteps,
        beta_schedule=config.beta_schedule,
        clip_sample=config.clip_sample,
        set_alpha_to_one=config.set_alpha_to_one,
        steps_offset=0,
        prediction_type=config.prediction_type,
    )


class DiffusionPolicy(nn.Module):
    """Encoders + U-Net + normalizers for one variant; batches come from `preprocess`.

    Batch keys: ``pose`` (B, T, 10) real units, ``energy`` (B, T, 2), ``contact`` (B, T),
    ``wrist`` (B, T, 3, S, S) and ``tactile`` (B, T, 2, 1, S, S) in [-1, 1] as the
    variant needs, and for training ``action`` (B, horizon, 10) real units.
    """

    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        self.config = config
        self.wrist_encoder = (
            ImageEncoder(config, config.wrist_encoder, 3) if config.uses_wrist else None
        )
        self.tactile_encoder = (
            ImageEncoder(config, config.tactile_encoder, 1) if config.uses_tactile else None
        )
        self.gate = LearnedGate(config.tau) if config.gated == "learned" else None
        self.augment = Augmenter(config)
        self.unet = ConditionalUnet1D(config)
        self.pose_normalizer = MinMaxNormalizer(unscaled=ROTATION_DIMS)
        # Relative actions get a range per chunk step (MinMaxNormalizer explains why).
        steps = config.horizon if config.relative_dims else None
        self.action_normalizer = MinMaxNormalizer(unscaled=ROTATION_DIMS, steps=steps)
        self.state_normalizer = MinMaxNormalizer(FRUIT_STATE_DIM) if config.uses_state else None
        self.scheduler = make_scheduler(config)
        self.cache_blank_features = False
        """Reuse the wrist features of a blank image across calls (set by `Policy` for
        frozen inference weights only; training and EMA copies change their weights)."""
        self._blank_features: torch.Tensor | None = None

    # -- observation encoding ------------------------------------------------------------
    def _view(self, images: torch.Tensor, colour: bool) -> torch.Tensor:
        """Images as the encoders see them: augmented in training, centre-cropped after."""
        if not self.config.augment:
            return images
        if self.training:
            return self.augment(images, colour=colour)
        return self.augment.centre(images)

    def _wrist_features(self, wrist: torch.Tensor, fast: bool) -> torch.Tensor:
        """(B, T, 3, S, S) -> (B, T, D); fast: one batch, blank frames from a cache."""
        batch, steps = wrist.shape[:2]
        images = self._view(wrist.flatten(0, 1), colour=True)
        if not fast:
            return torch.stack([self.wrist_encoder(im[None])[0] for im in images]).view(
                batch, steps, -1
            )
        # Contiguous, not channels-last: PyTorch's channels-last CPU GroupNorm sums x and x^2
        # in one pass, which on near-constant maps (a blank image) moved the paper policy's
        # actions by 1.3e-4 from the reference path; contiguous costs nothing on a Xeon.
        blank = (images == -1).flatten(1).all(dim=1)
        if self.config.gated != "image" or not blank.any():
            return self.wrist_encoder(images).reshape(batch, steps, -1)
        blank_feats = self._blank_features
        if blank_feats is None:
            blank_feats = self.wrist_encoder(torch.full_like(images[:1], -1.0))[0]
            if self.cache_blank_features:
                self._blank_features = blank_feats
        feats = blank_feats.expand(len(images), -1).clone()
        if not blank.all():
            feats[~blank] = self.wrist_encoder(images[~blank])
        return feats.view(batch, steps, -1)

    def _tactile_features(self, tactile: torch.Tensor, fast: bool) -> torch.Tensor:
        """(B, T, 2, 1, S, S) -> (B, T * 2 * D), ordered by step then sensor."""
        batch = tactile.shape[0]
        images = self._view(tactile.flatten(0, 2), colour=False)
        if not fast:
            return torch.cat([self.tactile_encoder(im[None]) for im in images]).view(batch, -1)
        return self.tactile_encoder(images).reshape(batch, -1)  # contiguous: see the wrist

    def global_condition(
        self, batch: Mapping[str, torch.Tensor], fast: bool = False
    ) -> torch.Tensor:
        """concat(wrist feats per step, normalised pose per step, tactile feats) (B, D);
        `state`: concat(normalised pose, normalised fruit state, log contact energy)."""
        pose = self.pose_normalizer.normalize(batch["pose"])
        if self.state_normalizer is not None:
            state = self.state_normalizer.normalize(batch["state"])
            energy = log_energy(batch["energy"], self.config.tau)
            return torch.cat([pose, state, energy], dim=-1).flatten(1)
        parts = []
        if self.config.uses_wrist:
            feats = self._wrist_features(batch["wrist"], fast)
            if self.config.gated == "features":
                feats = feats * (~batch["contact"]).unsqueeze(-1).to(feats.dtype)
            elif self.config.gated == "learned":
                feats = feats * self.gate(batch["energy"])
            parts.append(feats.flatten(1))
        parts.append(pose.flatten(1))
        if self.config.uses_tactile:
            parts.append(self._tactile_features(batch["tactile"], fast))
        return torch.cat(parts, dim=1)

    # -- training --------------------------------------------------------------------------
    def compute_loss(
        self, batch: Mapping[str, torch.Tensor]
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """MSE on the prediction target, plus action MSE per group (real units) of the
        one-step x0 estimate.

        Encoders run batched (the fast path): the per-frame naive path is only the
        reference for inference equality, and made CPU training ~2x slower.
        """
        cond = self.global_condition(batch, fast=True)
        actions = self.action_normalizer.normalize(self.to_relative(batch["action"], batch["pose"]))
        noise = torch.randn_like(actions)
        steps = torch.randint(
            0, self.config.num_train_timesteps, (len(actions),), device=actions.device
        )
        perturbed = noise + self.config.input_perturbation * torch.randn_like(noise)
        noisy = self.scheduler.add_noise(actions, perturbed, steps)
        pred = self.unet(noisy, steps, cond)
        loss = F.mse_loss(pred, self._target(actions, noise, steps))
        with torch.no_grad():
            x0 = self._x0(noisy, pred, steps).clamp(-1, 1)
            x0 = self.to_absolute(self.action_normalizer.unnormalize(x0), batch["pose"])
            metrics = {"loss": loss.item(), **self.action_errors(x0, batch["action"])}
        return loss, metrics

    def _target(
        self, actions: torch.Tensor, noise: torch.Tensor, steps: torch.Tensor
    ) -> torch.Tensor:
        """What the U-Net regresses for ``config.prediction_type``: the noise, the clean
        chunk, or the velocity sqrt(a) noise - sqrt(1 - a) chunk (the scheduler samples with
        the same reading of the network's output)."""
        kind = self.config.prediction_type
        if kind == "epsilon":
            return noise
        if kind == "sample":
            return actions
        return self.scheduler.get_velocity(actions, noise, steps)

    def _x0(self, noisy: torch.Tensor, pred: torch.Tensor, steps: torch.Tensor) -> torch.Tensor:
        """The one-step estimate of the clean chunk from the network's output."""
        alpha = self.scheduler.alphas_cumprod.to(noisy.device)[steps].view(-1, 1, 1)
        kind = self.config.prediction_type
        if kind == "epsilon":
            return (noisy - (1 - alpha).sqrt() * pred) / alpha.sqrt()
        if kind == "sample":
            return pred
        return alpha.sqrt() * noisy - (1 - alpha).sqrt() * pred

    def forward(self, batch: Mapping[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, float]]:
        """`compute_loss`: wrappers such as DistributedDataParallel sync through forward."""
        return self.compute_loss(batch)

    @staticmethod
    def action_errors(predicted: torch.Tensor, target: torch.Tensor) -> dict[str, float]:
        """MSE per action group between predicted and target actions, both in real units."""
        error = (predicted - target) ** 2
        return {f"mse_{name}": error[..., s].mean().item() for name, s in ACTION_GROUPS.items()}

    def to_relative(self, actions: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        """Absolute actions (B, H, 10) -> the network's targets: `relative_dims` minus the
        latest measured pose (B, T, 10) of the observation window; the rest unchanged."""
        dims = list(self.config.relative_dims)
        if not dims:
            return actions
        relative = actions.clone()
        relative[..., dims] -= pose[:, -1:, dims]
        return relative

    def to_absolute(self, actions: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        """The inverse of `to_relative` (``pose`` may have batch 1 for several draws)."""
        dims = list(self.config.relative_dims)
        if not dims:
            return actions
        absolute = actions.clone()
        absolute[..., dims] += pose[:, -1:, dims]
        return absolute

    # -- inference ----------------------------------------------------------------------------
    def _inference_scheduler(self) -> DDIMScheduler:
        scheduler = make_scheduler(self.config)
        scheduler.set_timesteps(self.config.num_inference_steps)
        return scheduler

    def sample(
        self, batch: Mapping[str, torch.Tensor], noise: torch.Tensor, fast: bool = True
    ) -> torch.Tensor:
        """DDIM from ``noise`` (B, horizon, 10) to an action chunk in real units.

        A batch of one observation window is shared by all B noise draws (the encoders
        run once).

        ``fast`` computes the FiLM condition terms once per chunk, the step terms of all
        timesteps in one batch, and runs each encoder once on all its frames; ``fast=False``
        is the straightforward reference (same outputs to float rounding).

        Runs on the device of ``noise``, which must be the model's; the scheduler's
        timesteps stay on the CPU, where DDIM indexes its coefficient tables with them.
        """
        scheduler = self._inference_scheduler()
        cond = self.global_condition(batch, fast=fast)
        if len(cond) == 1:
            cond = cond.expand(len(noise), -1)
        x = noise
        if fast:
            cond_terms = self.unet.film_cond_terms(cond)
            step_terms = self.unet.film_step_terms(scheduler.timesteps.to(x.device))
            for k, t in enumerate(scheduler.timesteps):
                films = [c + s[k] for c, s in zip(cond_terms, step_terms, strict=True)]
                eps = self.unet.forward_film(x, films, fast=True)
                x = scheduler.step(eps, t, x).prev_sample
        else:
            for t in scheduler.timesteps:
                eps = self.unet(x, t.to(x.device).expand(len(x)), cond)
                x = scheduler.step(eps, t, x).prev_sample
        return self.to_absolute(self.action_normalizer.unnormalize(x), batch["pose"])

    def train(self, mode: bool = True) -> DiffusionPolicy:
        self._blank_features = None  # weights may change: forget the blank-image features
        return super().train(mode)

    def _load_from_state_dict(self, *args: object, **kwargs: object) -> None:
        self._blank_features = None
        super()._load_from_state_dict(*args, **kwargs)  # type: ignore[arg-type]
