"""Policy package: preprocessing, gating, normalizer, model, fast inference, train, checkpoints.

Everything runs on a tiny synthetic store (32 px, 5 episodes of 14 steps) and a tiny
config, so the whole file takes well under a minute on a 2-core CPU.
"""

from __future__ import annotations

import copy
import csv
import json

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from dexfruit.data import EpisodeStore, KeySpec, StoreConfig
from dexfruit.data.sampler import window_steps
from dexfruit.policy import checkpoint as checkpoint_module
from dexfruit.policy.checkpoint import CheckpointError, load_model, save_checkpoint
from dexfruit.policy.config import PREDICTION_TYPES, PolicyConfig, cpu_config, paper_config
from dexfruit.policy.dataset import PolicyDataset
from dexfruit.policy.inference import Policy
from dexfruit.policy.model import MKL_PACKED_GEMM, DiffusionPolicy, conv1d
from dexfruit.policy.normalizer import MinMaxNormalizer
from dexfruit.policy.preprocess import collate, preprocess_frames
from dexfruit.policy.train import EMA, TrainingDiverged, train
from dexfruit.privileged import FRUIT_STATE_KEY
from dexfruit.tactile import TAU, tactile_energy

SIZE = 32
STEPS = 14
EPISODES = 5
CONTACT_FROM = 8
"""Steps >= CONTACT_FROM of every episode press the sensors (energy far above tau)."""


@pytest.fixture(autouse=True)
def _threads() -> None:
    torch.set_num_threads(1)


def tiny_config(**overrides: object) -> PolicyConfig:
    settings: dict[str, object] = {
        "image_size": SIZE,
        "horizon": 8,
        "n_action_steps": 4,
        "encoder_width": 8,
        "feature_dim": 16,
        "pool_heads": 2,
        "down_dims": (16, 32),
        "step_embed_dim": 16,
        "num_inference_steps": 8,
        "batch_size": 16,
        "warmup_steps": 5,
        "epochs": 2,
        "val_ratio": 0.2,
        "checkpoint_every": 2,
    }
    return cpu_config(**(settings | overrides))


def _episode(index: int) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Structured frames: the wrist image encodes episode and step, the pose moves linearly."""
    rng = np.random.default_rng(index)
    t = np.arange(STEPS)
    yy, xx = np.mgrid[0:SIZE, 0:SIZE]
    wrist = np.zeros((STEPS, SIZE, SIZE, 3), dtype=np.uint8)
    for step in t:
        wrist[step, ..., 0] = (xx * 8 + step * 10) % 256
        wrist[step, ..., 1] = (yy * 8 + index * 40) % 256
        wrist[step, ..., 2] = 60 + 10 * index
    ref = rng.integers(60, 200, (SIZE, SIZE, 3), dtype=np.uint8)
    tactile = np.repeat(ref[None], STEPS, axis=0)
    pressed = tactile[CONTACT_FROM:, 8:24, 8:24].astype(np.int16) + 40
    tactile[CONTACT_FROM:, 8:24, 8:24] = np.clip(pressed, 0, 255).astype(np.uint8)
    pose = np.zeros((STEPS, 10), dtype=np.float32)
    pose[:, 0] = 0.01 * t + 0.05 * index
    pose[:, 1] = 0.02 * index
    pose[:, 2] = 0.3 - 0.01 * t
    pose[:, 3] = 1.0  # identity rotation: rows (1, 0, 0), (0, 1, 0)
    pose[:, 7] = 1.0
    pose[:, 9] = (t >= CONTACT_FROM).astype(np.float32)
    action = np.concatenate([pose[1:], pose[-1:]])
    fruit_state = np.tile(np.float32([0.05 * index, 0.0, 0.03, 0.01]), (STEPS, 1))
    episode = {
        FRUIT_STATE_KEY: fruit_state,
        "wrist_rgb": wrist,
        "tactile_left": tactile,
        "tactile_right": tactile.copy(),
        "pose": pose,
        "action": action,
    }
    return episode, {"tactile_left": ref, "tactile_right": ref}


@pytest.fixture(scope="module")
def store_path(tmp_path_factory: pytest.TempPathFactory) -> str:
    path = tmp_path_factory.mktemp("policy") / "tiny.zarr"
    extra = {FRUIT_STATE_KEY: KeySpec("float32", (4,))}
    store = EpisodeStore.create(
        path, StoreConfig(image_size=SIZE, tactile_size=SIZE, extra_keys=extra)
    )
    for i in range(EPISODES):
        episode, refs = _episode(i)
        store.append_episode(episode, refs, {"success": True, "seed": i})
    store.close()
    return str(path)


def _obs_history(episode: dict[str, np.ndarray], refs: dict, steps: list[int]) -> list[dict]:
    return [
        {
            "wrist_rgb": episode["wrist_rgb"][s],
            "tactile_left": episode["tactile_left"][s],
            "tactile_right": episode["tactile_right"][s],
            "tactile_left_ref": refs["tactile_left"],
            "tactile_right_ref": refs["tactile_right"],
            "pose": episode["pose"][s].astype(np.float64),
            FRUIT_STATE_KEY: episode[FRUIT_STATE_KEY][s].astype(np.float64),
        }
        for s in steps
    ]


# -- config -------------------------------------------------------------------------------


def test_config_json_round_trip(tmp_path) -> None:
    config = tiny_config(variant="touch", gate="learned")
    config.save(tmp_path / "config.json")
    assert PolicyConfig.load(tmp_path / "config.json") == config
    with pytest.raises(ValueError, match="variant"):
        PolicyConfig(variant="sight")


def test_global_condition_is_3092_at_paper_settings() -> None:
    config = paper_config()
    assert config.global_cond_dim == 2 * 512 + 2 * 10 + 2 * 2 * 512 == 3092
    assert paper_config(variant="vision").global_cond_dim == 2 * 512 + 20
    assert paper_config(variant="touch").global_cond_dim == 2 * 2 * 512 + 20
    model = DiffusionPolicy(config)
    assert all(b.film_cond.in_features == 3092 for b in model.unet.blocks())
    assert sum(p.numel() for p in model.unet.parameters()) == pytest.approx(107e6, rel=0.02)


# -- preprocessing and gating -------------------------------------------------------------


@pytest.mark.parametrize("variant", ["dexfruit", "state"])
def test_dataset_and_predict_paths_give_identical_tensors(store_path: str, variant: str) -> None:
    config = tiny_config(variant=variant)
    dataset = PolicyDataset(store_path, config, "train")
    store = EpisodeStore.open(store_path)
    for idx in (0, 5, len(dataset) - 1):
        row = dataset.sampler.indices[idx]
        item = dataset[idx]
        episode = int(row[4])
        ep, _ = _episode(episode)
        start = store.episode_slice(episode).start
        steps = [int(s) - start for s in window_steps(row, config.n_obs_steps)]
        policy = Policy(DiffusionPolicy(config))
        batch = policy.batch(_obs_history(ep, _episode(episode)[1], steps))
        keys = {"dexfruit": {"wrist", "tactile"}, "state": {"state"}}[variant]
        assert set(item) == keys | {"pose", "energy", "contact", "action"}
        for key in keys | {"pose", "energy", "contact"}:
            assert torch.equal(batch[key][0], item[key]), key


@pytest.mark.parametrize(
    ("variant", "gate"),
    [("dexfruit", "image"), ("dexfruit", "features"), ("vision", "image"), ("state", "image")],
)
def test_cached_frames_give_the_same_windows_as_reading_the_store(
    store_path: str, variant: str, gate: str
) -> None:
    for split in ("train", "val"):
        cached = PolicyDataset(store_path, tiny_config(variant=variant, gate=gate), split)
        read = PolicyDataset(
            store_path, tiny_config(variant=variant, gate=gate, frame_cache_mb=0), split
        )
        assert cached.cached and not read.cached and len(cached) == len(read) > 0
        for idx in range(len(read)):  # every window, episode edges (padding) included
            a, b = cached[idx], read[idx]
            assert a.keys() == b.keys()
            for key in a:
                assert torch.equal(a[key], b[key]), (split, idx, key)


def test_frames_over_the_cache_budget_are_read_from_the_store(store_path: str) -> None:
    need = PolicyDataset(store_path, tiny_config(frame_cache_mb=0), "train").cache_bytes()
    fits = PolicyDataset(store_path, tiny_config(frame_cache_mb=1.01 * need / 2**20), "train")
    assert fits.cached
    assert sum(t.numel() * t.element_size() for t in fits._frames.values()) == need
    over = PolicyDataset(store_path, tiny_config(frame_cache_mb=0.99 * need / 2**20), "train")
    assert not over.cached


def test_energy_matches_the_store_and_the_image_gate_blanks_exact_steps(store_path: str) -> None:
    config = tiny_config(variant="dexfruit", gate="image")
    episode, refs = _episode(2)
    frames = {k: episode[k] for k in ("wrist_rgb", "tactile_left", "tactile_right", "pose")}
    frames |= {f"{k}_ref": v for k, v in refs.items()}
    out = preprocess_frames(frames, config)
    stored = EpisodeStore.open(store_path).get_episode(2, ["contact_energy"])["contact_energy"]
    np.testing.assert_allclose(out["energy"].numpy(), stored, rtol=1e-6)
    expected = np.array(
        [tactile_energy(f, refs["tactile_left"]) >= TAU for f in frames["tactile_left"]]
    )
    assert expected.tolist() == [s >= CONTACT_FROM for s in range(STEPS)]
    assert out["contact"].numpy().tolist() == expected.tolist()
    blank = (out["wrist"] == -1).flatten(1).all(dim=1).numpy()
    assert blank.tolist() == expected.tolist()  # blanked exactly at contact steps
    # One sensor alone suffices; other variants never blank.
    one = frames | {"tactile_right": np.repeat(refs["tactile_right"][None], STEPS, 0)}
    assert preprocess_frames(one, config)["contact"].numpy().tolist() == expected.tolist()
    plain = preprocess_frames(frames, tiny_config(variant="vision_touch"))
    assert not (plain["wrist"] == -1).flatten(1).all(dim=1).any()
    assert torch.equal(plain["tactile"], out["tactile"])


def test_feature_gate_zeroes_wrist_features_at_contact_steps() -> None:
    config = tiny_config(variant="dexfruit", gate="features")
    torch.manual_seed(0)
    model = DiffusionPolicy(config).eval()
    episode, refs = _episode(0)
    steps = [CONTACT_FROM - 1, CONTACT_FROM]
    batch = Policy(model).batch(_obs_history(episode, refs, steps))
    assert batch["contact"][0].tolist() == [False, True]
    cond = model.global_condition(batch)
    d = config.feature_dim
    assert cond[0, :d].abs().sum() > 0 and torch.all(cond[0, d : 2 * d] == 0)
    assert (batch["wrist"] != -1).any()  # the image itself is not blanked by this gate


# -- normalizer ---------------------------------------------------------------------------


def test_normalizer_round_trip_and_constant_dims() -> None:
    rng = np.random.default_rng(0)
    data = rng.normal(size=(200, 10)).astype(np.float32)
    data[:, 4] = 0.7  # a constant dimension
    norm = MinMaxNormalizer().fit(data)
    x = torch.from_numpy(data)
    y = norm.normalize(x)
    assert y.min() >= -1 - 1e-6 and y.max() <= 1 + 1e-6 and torch.isfinite(y).all()
    assert torch.all(y[:, 4] == 0)
    torch.testing.assert_close(norm.unnormalize(y), x, atol=1e-5, rtol=1e-5)
    clone = MinMaxNormalizer()
    clone.load_state_dict(norm.state_dict())
    torch.testing.assert_close(clone.normalize(x), y)


def test_normalizer_passes_unscaled_dims_through_and_never_blows_up_tilt_noise() -> None:
    rng = np.random.default_rng(1)
    data = rng.normal(size=(300, 10)).astype(np.float32)
    data[:, 5] = 1e-4 * rng.normal(size=300)  # a rotation entry that is nearly constant
    data[:, 8] = -1.0  # a constant rotation entry
    norm = MinMaxNormalizer(unscaled=range(3, 9)).fit(data)
    x = torch.from_numpy(data)
    y = norm.normalize(x)
    torch.testing.assert_close(y[:, 3:9], x[:, 3:9])  # rotation entries: as they are
    assert y[:, 5].abs().max() < 1e-3  # tilt noise stays noise, not a full-scale input
    scaled = MinMaxNormalizer().fit(data).normalize(x)
    assert scaled[:, 5].abs().max() > 0.5  # what plain min/max scaling did to it
    back = norm.unnormalize(y)
    torch.testing.assert_close(back[:, :8], x[:, :8], atol=1e-5, rtol=1e-5)
    assert torch.all(back[:, 8] == -1.0)  # constant: exactly its value
    assert norm.stats()["unscaled"] == [False] * 3 + [True] * 6 + [False]


# -- model --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("variant", "relative"),
    [("vision", ()), ("touch", ()), ("vision_touch", ()), ("dexfruit", ()), ("state", ())]
    + [("dexfruit", (0, 1, 2, 9))],
)
def test_every_variant_overfits_the_tiny_store(
    store_path: str, variant: str, relative: tuple[int, ...]
) -> None:
    # A one-level U-Net learns fast: after 80 steps the loss on fixed draws of noise and
    # timesteps (16 per window) is 89-3800x lower than before (2026-12-20), 10x is the bar.
    config = tiny_config(
        variant=variant,
        augment=False,
        input_perturbation=0.0,
        down_dims=(64,),
        step_embed_dim=32,
        relative_dims=relative,
    )
    dataset = PolicyDataset(store_path, config, "train")
    batch = collate([dataset[i] for i in range(0, len(dataset), len(dataset) // 4)][:4])
    probe = {k: v.repeat_interleave(16, dim=0) for k, v in batch.items()}
    torch.manual_seed(0)
    model = DiffusionPolicy(config)
    model.pose_normalizer.fit(batch["pose"].flatten(0, 1))
    model.action_normalizer.fit(model.to_relative(batch["action"], batch["pose"]))
    if variant == "state":
        model.state_normalizer.fit(batch["state"].flatten(0, 1))

    def probe_loss() -> float:
        torch.manual_seed(123)
        with torch.no_grad():
            return model.compute_loss(probe)[0].item()

    before = probe_loss()
    optimizer = torch.optim.AdamW(model.parameters(), lr=4e-3)
    for _ in range(80):
        loss, metrics = model.compute_loss(batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert set(metrics) == {"loss", "mse_position", "mse_rotation", "mse_gripper"}
    assert before / probe_loss() >= 10


@pytest.mark.parametrize("kind", PREDICTION_TYPES)
def test_training_target_and_sampler_read_the_network_alike(kind: str) -> None:
    """A network that outputs its training target exactly recovers the clean chunk, both in
    the loss's one-step estimate and in DDIM's own reading of the output (the loss once
    regressed the noise whatever the prediction type, so "sample" sampled garbage)."""
    model = DiffusionPolicy(tiny_config(variant="state", prediction_type=kind))
    generator = torch.Generator().manual_seed(0)
    actions = torch.rand(5, model.config.horizon, 10, generator=generator) * 2 - 1
    noise = torch.randn(actions.shape, generator=generator)
    steps = torch.tensor([0, 3, 10, 25, 49])
    noisy = model.scheduler.add_noise(actions, noise, steps)
    target = model._target(actions, noise, steps)
    torch.testing.assert_close(model._x0(noisy, target, steps), actions, atol=1e-4, rtol=0)
    sampler = model._inference_scheduler()
    for i, t in enumerate(steps):
        out = sampler.step(target[i : i + 1], t, noisy[i : i + 1])
        torch.testing.assert_close(out.pred_original_sample, actions[i : i + 1], atol=1e-4, rtol=0)


@pytest.mark.parametrize("gate", ["image", "learned"])
def test_fast_and_naive_inference_agree(gate: str) -> None:
    config = tiny_config(variant="dexfruit", gate=gate)
    torch.manual_seed(0)
    model = DiffusionPolicy(config)
    episode, refs = _episode(1)
    noise = torch.randn(1, config.horizon, 10, generator=torch.Generator().manual_seed(3))
    fast, naive = Policy(model, fast=True), Policy(model, fast=False)
    for steps in ([2, 3], [CONTACT_FROM - 1, CONTACT_FROM], [10, 11]):  # free, mixed, contact
        history = _obs_history(episode, refs, steps)
        for _ in range(2):  # the second call uses the cached blank-image features
            a, b = fast.predict_chunk(history, noise), naive.predict_chunk(history, noise)
            np.testing.assert_allclose(a, b, atol=1e-4)


@pytest.mark.parametrize(("variant", "gate"), [("vision_touch", "image"), ("dexfruit", "learned")])
def test_sampling_keeps_every_tensor_on_the_models_device(variant: str, gate: str) -> None:
    """On the meta device any tensor left on the CPU (as DDIM's timesteps once were, which
    crashed sampling, and so validation, on a GPU) fails the op that mixes them. The image
    gate branches on pixel values, which meta tensors do not have; CUDA covers it below."""
    config = tiny_config(variant=variant, gate=gate)
    policy = Policy(DiffusionPolicy(config), device="meta")
    episode, refs = _episode(1)
    batch = policy.batch(_obs_history(episode, refs, [2, 3]))
    noise = torch.zeros(1, config.horizon, 10, device="meta")
    with torch.inference_mode():
        for fast in (True, False):
            actions = policy.model.sample(batch, noise, fast=fast)
            assert actions.device.type == "meta" and actions.shape == noise.shape


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
@pytest.mark.parametrize("fast", [True, False])
def test_a_policy_on_the_gpu_gives_the_cpu_actions(fast: bool, monkeypatch) -> None:
    monkeypatch.setattr(torch.backends.cudnn, "allow_tf32", False)  # TF32 keeps 10 bits
    config = tiny_config(variant="dexfruit")
    torch.manual_seed(0)
    model = DiffusionPolicy(config)
    cpu = Policy(model, fast=fast)
    gpu = Policy(copy.deepcopy(model), fast=fast, device="cuda")
    episode, refs = _episode(1)
    for steps in ([2, 3], [CONTACT_FROM - 1, CONTACT_FROM], [10, 11]):  # free, mixed, contact
        history = _obs_history(episode, refs, steps)
        np.testing.assert_allclose(
            gpu.predict_chunk(history), cpu.predict_chunk(history), atol=1e-4
        )


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a CUDA GPU")
def test_asking_for_a_missing_or_unknown_device_fails_clearly() -> None:
    model = DiffusionPolicy(tiny_config())
    with pytest.raises(ValueError, match="sees no CUDA GPU"):
        Policy(model, device="cuda")
    with pytest.raises(ValueError, match="unknown torch device 'gpu'"):
        Policy(model, device="gpu")


def test_fast_encoders_match_the_reference_on_blank_images_at_paper_size() -> None:
    """Blank images (a gated wrist, an untouched sensor) are near-constant maps, where a
    one-pass GroupNorm (PyTorch's channels-last CPU kernel) drifts at 224 px."""
    config = paper_config()
    torch.manual_seed(0)
    model = DiffusionPolicy(config).eval()
    size = config.image_size
    wrist = torch.full((1, 2, 3, size, size), -1.0)
    tactile = torch.full((1, 2, 2, 1, size, size), -1.0)
    with torch.inference_mode():
        for features, images in (
            (model._wrist_features, wrist),
            (model._tactile_features, tactile),
        ):
            fast, reference = features(images, fast=True), features(images, fast=False)
            torch.testing.assert_close(fast, reference, atol=1e-5, rtol=0)


@pytest.mark.skipif(not MKL_PACKED_GEMM, reason="this torch has no MKL packed GEMM")
def test_packed_conv_matches_conv1d_and_repacks_after_a_weight_update() -> None:
    torch.manual_seed(0)
    conv = torch.nn.Conv1d(16, 32, 5, padding=2)
    x = torch.randn(1, 16, 8)
    for update in (lambda w: w.mul_(2), lambda w: w.copy_(torch.randn_like(w))):
        with torch.inference_mode():
            torch.testing.assert_close(conv1d(conv, x, fast=True), conv(x))
        with torch.no_grad():
            update(conv.weight)  # in place: the cached packed weight must not be used
        with torch.inference_mode():
            torch.testing.assert_close(conv1d(conv, x, fast=True), conv(x))
    conv.weight.data = torch.randn_like(conv.weight)  # a swap keeps the version counter
    with torch.inference_mode():
        torch.testing.assert_close(conv1d(conv, x, fast=True), conv(x))
    torch.testing.assert_close(conv1d(conv, x, fast=True), conv(x))  # autograd: plain addmm


def test_several_samples_give_the_median_of_single_draws() -> None:
    config = tiny_config(variant="vision_touch")
    torch.manual_seed(0)
    model = DiffusionPolicy(config)
    episode, refs = _episode(1)
    history = _obs_history(episode, refs, [4, 5])
    noise = torch.randn(5, config.horizon, 10, generator=torch.Generator().manual_seed(2))
    single = Policy(model)
    draws = np.stack([single.predict_chunk(history, noise[i : i + 1]) for i in range(5)])
    np.testing.assert_allclose(
        Policy(model, samples=5).predict_chunk(history, noise), np.median(draws, 0), atol=1e-5
    )
    assert Policy(model, samples=5).predict(history).shape == (config.n_action_steps, 10)
    with pytest.raises(ValueError, match="samples"):
        Policy(model, samples=0)


def test_augmentation_is_on_in_training_only() -> None:
    config = tiny_config(variant="vision_touch")
    torch.manual_seed(0)
    model = DiffusionPolicy(config)
    episode, refs = _episode(0)
    batch = Policy(DiffusionPolicy(config)).batch(_obs_history(episode, refs, [1, 2]))
    model.train()
    assert not torch.equal(model.global_condition(batch), model.global_condition(batch))
    policy = Policy(model)  # eval mode
    with torch.no_grad():
        assert torch.equal(model.global_condition(batch), model.global_condition(batch))
    history = _obs_history(episode, refs, [1, 2])
    policy.reset(7)
    first = policy.predict(history)
    policy.reset(7)
    np.testing.assert_array_equal(first, policy.predict(history))
    assert first.shape == (config.n_action_steps, 10) and first.dtype == np.float64


def test_blanked_wrist_stays_black_under_augmentation() -> None:
    model = DiffusionPolicy(tiny_config())
    images = -torch.ones(4, 3, SIZE, SIZE)
    assert torch.allclose(model.augment(images, colour=True), images, atol=1e-6)
    assert torch.equal(model.augment.centre(images), images)  # exactly: the gate's cache


def test_evaluation_sees_the_centre_of_the_training_crop(monkeypatch) -> None:
    # Training zooms every image by 1/crop_ratio (random shift, rotation); evaluation must
    # see the same scale: the training warp with no shift and no rotation.
    model = DiffusionPolicy(tiny_config())
    images = torch.rand(3, 3, SIZE, SIZE) * 2 - 1
    centre = model.augment.centre(images)
    assert not torch.allclose(centre, images, atol=1e-2)  # zoomed, not the raw image
    monkeypatch.setattr(model.augment, "_uniform", lambda n, lo, hi, like: torch.zeros(n))
    torch.testing.assert_close(model.augment(images, colour=False), centre)
    model.eval()
    torch.testing.assert_close(model._view(images, colour=True), centre)


# -- training, checkpoints, resume, NaN ----------------------------------------------------


def test_ema_moves_each_weight_by_the_scheduled_decay() -> None:
    config = tiny_config()
    torch.manual_seed(0)
    model = DiffusionPolicy(config)
    ema = EMA(model, config)
    ema.step = 40
    decay = 1 - (1 + 40 / config.ema_inv_gamma) ** -config.ema_power
    assert ema.decay() == pytest.approx(decay)
    before = [p.clone() for p in ema.model.parameters()]
    with torch.no_grad():
        for p in model.parameters():
            p.add_(torch.randn_like(p))
    ema.update(model)
    for old, new, current in zip(before, ema.model.parameters(), model.parameters(), strict=True):
        torch.testing.assert_close(new, decay * old + (1 - decay) * current)
    assert ema.step == 41


def test_the_state_reference_trains_saves_its_normaliser_and_needs_the_fruit_state(
    store_path: str, tmp_path
) -> None:
    last = train(tiny_config(variant="state", epochs=1), store_path, tmp_path, progress=False)
    stats = json.loads((last / "normalizer.json").read_text())["state"]
    # Fitted on the training episodes' fruit states as seen from the tool: the fruit stands
    # still while the tool moves, so its x offset is 0.05 * episode - x_tool = -0.01 * step.
    assert stats["min"][0] == pytest.approx(-0.01 * (STEPS - 1), abs=1e-6)
    assert stats["max"][0] == pytest.approx(0.0, abs=1e-6)
    policy = Policy.load(last, variant="state")
    episode, refs = _episode(2)
    history = _obs_history(episode, refs, [4, 5])
    assert policy.predict(history).shape == (4, 10)
    blind = [{k: v for k, v in o.items() if k != FRUIT_STATE_KEY} for o in history]
    with pytest.raises(CheckpointError, match="fruit_state: missing"):
        policy.predict(blind)


def test_relative_actions_round_trip_and_their_normaliser_covers_every_window(
    store_path: str,
) -> None:
    from dexfruit.policy.dataset import training_lowdim

    config = tiny_config(relative_dims=(9, 0, 1, 2, 9))
    assert config.relative_dims == (0, 1, 2, 9)
    with pytest.raises(ValueError, match="relative_dims"):
        tiny_config(relative_dims=(10,))
    model = DiffusionPolicy(config)
    dataset = PolicyDataset(store_path, config, "train")
    batch = collate([dataset[i] for i in range(len(dataset))])
    relative = model.to_relative(batch["action"], batch["pose"])
    torch.testing.assert_close(model.to_absolute(relative, batch["pose"]), batch["action"])
    # Relative to the latest observed pose: x moves 0.01 per step and the action is the next
    # pose, so at the latest observed step it is +0.01 (0 only where the last step repeats).
    step_x = relative[:, 1, 0].numpy()
    assert np.isclose(step_x, 0.01, atol=1e-6).mean() > 0.8
    assert np.isclose(step_x, 0.01, atol=1e-6).sum() + np.isclose(step_x, 0.0).sum() == len(step_x)
    # Every window's target lies within its chunk step's fitted range, and the range grows
    # with the step: one step ahead spans one step of motion, the last spans the horizon.
    fitted = torch.from_numpy(training_lowdim(store_path, config)["action"])
    assert fitted.shape[1:] == (config.horizon, 10)
    low, high = fitted.min(dim=0).values, fitted.max(dim=0).values
    assert bool(((relative >= low - 1e-6) & (relative <= high + 1e-6)).all())
    assert high[1, 0] - low[1, 0] < high[-1, 0] - low[-1, 0]
    model.action_normalizer.fit(fitted)
    normalized = model.action_normalizer.normalize(relative)
    assert normalized.abs().max() <= 1 + 1e-5
    torch.testing.assert_close(model.action_normalizer.unnormalize(normalized), relative)


def test_train_checkpoint_resume_and_load(store_path: str, tmp_path) -> None:
    config = tiny_config(variant="dexfruit", epochs=2)
    out = tmp_path / "run"
    last = train(config, store_path, out, progress=False)
    assert last.is_symlink() and last.resolve().name == "epoch_0002"
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert [r["epoch"] for r in rows] == ["1", "2"]
    assert {"train/loss", "val/loss", "val/mse_position", "val/sample_mse_gripper"} <= set(rows[0])
    assert any((out / "tb").iterdir())
    meta = json.loads((last / "meta.json").read_text())
    assert meta["variant"] == "dexfruit" and meta["fingerprint"]["n_episodes"] == EPISODES
    assert PolicyConfig.load(last / "config.json") == config

    # Checkpoint round trip: the loaded policy acts exactly as the saved EMA weights.
    policy = Policy.load(last, variant="dexfruit")
    ema, _ = load_model(last)
    episode, refs = _episode(3)
    history = _obs_history(episode, refs, [4, 5])
    noise = torch.randn(1, config.horizon, 10, generator=torch.Generator().manual_seed(0))
    np.testing.assert_array_equal(
        policy.predict_chunk(history, noise), Policy(ema).predict_chunk(history, noise)
    )
    assert not policy.model.training

    with pytest.raises(CheckpointError, match="'dexfruit' policy, not the requested 'touch'"):
        Policy.load(last, variant="touch")
    small = [dict(o, wrist_rgb=o["wrist_rgb"][:16, :16]) for o in history]
    with pytest.raises(CheckpointError, match="wrist_rgb"):
        policy.predict(small)

    # Resume for one more epoch, then a NaN loss stops the next run and keeps `last`.
    resumed = train(
        tiny_config(variant="dexfruit", epochs=3), store_path, out, resume=True, progress=False
    )
    assert resumed.resolve().name == "epoch_0003"
    assert [r["epoch"] for r in csv.DictReader((out / "metrics.csv").open())] == ["1", "2", "3"]
    with pytest.raises(CheckpointError, match="config fields"):
        train(tiny_config(variant="dexfruit", epochs=4, lr=1.0), store_path, out, resume=True)

    original = DiffusionPolicy.compute_loss

    def poisoned(self: DiffusionPolicy, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        loss, metrics = original(self, batch)
        return loss * float("nan"), metrics | {"loss": float("nan")}

    DiffusionPolicy.compute_loss = poisoned  # type: ignore[method-assign]
    try:
        with pytest.raises(TrainingDiverged, match="loss is nan"):
            train(
                tiny_config(variant="dexfruit", epochs=5),
                store_path,
                out,
                resume=True,
                progress=False,
            )
    finally:
        DiffusionPolicy.compute_loss = original  # type: ignore[method-assign]
    assert (out / "checkpoints" / "last").resolve().name == "epoch_0003"
    Policy.load(out / "checkpoints" / "last").predict(history)  # still a complete checkpoint


def test_rewriting_a_checkpoint_keeps_last_complete(store_path: str, tmp_path, monkeypatch) -> None:
    """A kill while an epoch's checkpoint is written again (the old one being removed, or
    the new one just renamed into place) leaves `last` naming a complete checkpoint."""
    last = train(tiny_config(variant="touch", epochs=1), store_path, tmp_path, progress=False)
    ckpt_dir, name = last.parent, last.resolve().name
    model, meta = load_model(last, weights="model")

    def killed(path, *args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(checkpoint_module.shutil, "rmtree", killed)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(ckpt_dir, name, model, model, meta["fingerprint"], {"epoch": 0})
    Policy.load(tmp_path)  # `last` names the staged copy, complete
    monkeypatch.undo()

    staged = ckpt_dir / f".{name}.tmp-12345"  # killed after the rename, before `last` moved back
    (ckpt_dir / "last").unlink()
    (ckpt_dir / "last").symlink_to(staged.name)
    assert checkpoint_module.last_checkpoint(ckpt_dir) == ckpt_dir / name
    Policy.load(tmp_path)
    train(tiny_config(variant="touch", epochs=2), store_path, tmp_path, resume=True, progress=False)
    assert (ckpt_dir / "last").resolve().name == "epoch_0002"


def test_warm_start_copies_the_donor_weights_and_refuses_another_network(
    store_path: str, tmp_path
) -> None:
    donor = train(
        tiny_config(variant="touch", epochs=1), store_path, tmp_path / "a", progress=False
    )
    # lr 0: the new run's weights stay the donor's, so its policy must act as the donor's.
    still = tiny_config(variant="touch", epochs=1, lr=0.0, warmup_steps=0)
    last = train(still, store_path, tmp_path / "b", progress=False, init_from=donor)
    episode, refs = _episode(2)
    history = _obs_history(episode, refs, [3, 4])
    noise = torch.randn(1, still.horizon, 10, generator=torch.Generator().manual_seed(1))
    np.testing.assert_allclose(
        Policy.load(last).predict_chunk(history, noise),
        Policy.load(donor).predict_chunk(history, noise),
        atol=1e-5,
    )
    assert PolicyConfig.load(last / "config.json").extra["init_from"] == str(donor.resolve())
    assert "init_from" not in still.extra  # the caller's config is left as it was
    more = tiny_config(variant="touch", epochs=2, lr=0.0, warmup_steps=0)
    train(more, store_path, tmp_path / "b", resume=True, progress=False)  # keeps the provenance
    assert PolicyConfig.load(tmp_path / "b" / "config.json").extra["init_from"] == str(
        donor.resolve()
    )
    with pytest.raises(CheckpointError, match="not the requested 'vision'"):
        train(tiny_config(variant="vision"), store_path, tmp_path / "c", init_from=donor)
    with pytest.raises(CheckpointError, match="kernel_size"):
        wider = tiny_config(variant="touch", kernel_size=3)
        train(wider, store_path, tmp_path / "d", init_from=donor)
    with pytest.raises(ValueError, match="resume"):
        train(still, store_path, tmp_path / "b", resume=True, init_from=donor)


def test_warm_start_may_switch_the_gate(store_path: str, tmp_path) -> None:
    """The gate options start from one trained image-gate model: all but the gate carries over."""
    donor = train(tiny_config(epochs=1), store_path, tmp_path / "image", progress=False)
    donor_weights = load_file(donor / "ema.safetensors")
    for gate in ("features", "learned"):
        still = tiny_config(gate=gate, epochs=1, lr=0.0, warmup_steps=0)
        last = train(still, store_path, tmp_path / gate, progress=False, init_from=donor)
        weights = load_file(last / "ema.safetensors")
        shared = [k for k in donor_weights if "_normalizer." not in k]
        assert shared
        for key in shared:
            torch.testing.assert_close(weights[key], donor_weights[key], rtol=0, atol=1e-6)
        assert any(k.startswith("gate.") for k in weights) == (gate == "learned")
        back = tiny_config(epochs=1, lr=0.0, warmup_steps=0)
        train(back, store_path, tmp_path / f"{gate}-image", progress=False, init_from=last)
