"""Look at recorded episodes: a video or a rerun recording of one episode, and a plot of
actions across episodes.

The video shows, per step, the wrist image, both DenseTact images and their difference
images (`dexfruit.video.sensor_mosaic`, as the policy sees them), above a strip with the
contact energy of both sensors against tau and the gripper command, with a cursor at the
current step.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402

from dexfruit.data.store import EpisodeStore  # noqa: E402
from dexfruit.tactile import TAU, reference_key  # noqa: E402
from dexfruit.video import check_video_path, sensor_mosaic, write_video  # noqa: E402

ACTION_LABELS = ("x", "y", "z", "r00", "r01", "r02", "r10", "r11", "r12", "gripper")


def _figure_pixels(fig) -> np.ndarray:
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return image


def _strip(energy: np.ndarray, gripper: np.ndarray, width: int, hz: float):
    """The time-series strip and the pixel column of each step (for the cursor)."""
    dpi = 100
    fig, ax = plt.subplots(figsize=(width / dpi, 1.6), dpi=dpi)
    t = np.arange(len(energy)) / hz
    ax.semilogy(t, np.maximum(energy[:, 0], 1), label="energy left", color="tab:red")
    ax.semilogy(t, np.maximum(energy[:, 1], 1), label="energy right", color="tab:blue")
    ax.axhline(TAU, color="k", ls="--", lw=0.8, label="tau")
    ax.set_xlim(t[0], t[-1] if len(t) > 1 else 1.0)
    ax.set_xlabel("time (s)", fontsize=7)
    ax.tick_params(labelsize=6)
    twin = ax.twinx()
    twin.plot(t, gripper, color="tab:green", label="gripper cmd")
    twin.set_ylim(-0.05, 1.05)
    twin.tick_params(labelsize=6)
    lines = ax.get_legend_handles_labels()[0] + twin.get_legend_handles_labels()[0]
    ax.legend(lines, [line.get_label() for line in lines], fontsize=6, loc="upper left", ncol=4)
    fig.tight_layout(pad=0.3)
    fig.canvas.draw()
    x0, x1 = ax.get_xlim()
    columns = [ax.transData.transform((ti, 1.0))[0] for ti in t] if x1 > x0 else [0] * len(t)
    return _figure_pixels(fig), np.asarray(columns, dtype=int)


def episode_frames(store: EpisodeStore, index: int, tile: int = 128) -> list[np.ndarray]:
    """One RGB frame per step of episode `index`."""
    ep = store.get_episode(index)
    refs = {reference_key(k): ref for k, ref in store.references(index).items()}
    top = sensor_mosaic(ep | refs, tile)
    strip, columns = _strip(
        ep["contact_energy"], ep["action"][:, 9], top.shape[2], float(store.attrs["control_hz"])
    )
    width = top.shape[2]
    if strip.shape[1] != width:  # figure sizes round to whole pixels
        pad = max(width - strip.shape[1], 0)
        strip = np.pad(strip, ((0, 0), (0, pad), (0, 0)), constant_values=255)[:, :width]
    frames = []
    for t in range(len(top)):
        bottom = strip.copy()
        x = int(np.clip(columns[t], 0, width - 2))
        bottom[:, x : x + 2] = (40, 40, 40)
        frames.append(np.concatenate([top[t], bottom], axis=0))
    return frames


def _check_episode(store: EpisodeStore, index: int) -> None:
    if store.n_episodes == 0:
        raise ValueError(f"{store.path} holds no episodes to view")
    if not 0 <= index < store.n_episodes:
        raise ValueError(
            f"{store.path} has episodes 0-{store.n_episodes - 1}; there is no episode {index}"
        )


def write_episode_video(store_path: str | Path, index: int, out: str | Path) -> Path:
    """Write episode `index` as .mp4 or .gif (by suffix), via a temporary file.

    The name is checked before any frame is rendered, so a typo costs no waiting.
    """
    out = check_video_path(out)
    with EpisodeStore.open(store_path) as store:
        _check_episode(store, index)
        frames = episode_frames(store, index)
        fps = float(store.attrs["control_hz"])
    return write_video(out, frames, fps)


def write_episode_rerun(store_path: str | Path, index: int, out: str | Path) -> Path:
    """Write episode `index` as a rerun recording (.rrd; open it with ``rerun OUT.rrd``):
    the streams of `RerunLog`, on one timeline."""
    from dexfruit.data.rerun_log import RerunLog  # the recording SDK loads only here

    with EpisodeStore.open(store_path) as store:
        _check_episode(store, index)
        ep, refs = store.get_episode(index), store.references(index)
        hz = float(store.attrs["control_hz"])
    refs = {reference_key(key): frame for key, frame in refs.items()}
    with RerunLog(out, f"{Path(store_path).name}-episode-{index}", hz) as log:
        for t in range(len(ep["pose"])):
            log.step({k: v[t] for k, v in ep.items()} | refs, ep["action"][t])
    return Path(out)


def plot_actions(store_path: str | Path, out: str | Path, max_episodes: int = 50) -> Path:
    """All 10 action dimensions over time, one line per episode, as a PNG (or any image
    format matplotlib writes, by suffix; an unknown one is refused before any reading)."""
    out = Path(out)
    if out.suffix.lower().lstrip(".") not in FigureCanvasAgg.get_supported_filetypes():
        raise ValueError(f"--actions-plot {out} must name an image file, e.g. actions.png")
    with EpisodeStore.open(store_path) as store:
        n = min(store.n_episodes, max_episodes)
        if n == 0:
            raise ValueError(f"{store_path} holds no episodes to plot")
        hz = float(store.attrs["control_hz"])
        actions = [store.get_episode(i, ["action"])["action"] for i in range(n)]
    fig, axes = plt.subplots(2, 5, figsize=(15, 5), dpi=100, sharex=True)
    for dim, ax in enumerate(axes.ravel()):
        for a in actions:
            ax.plot(np.arange(len(a)) / hz, a[:, dim], lw=0.7, alpha=0.6)
        ax.set_title(ACTION_LABELS[dim], fontsize=9)
        ax.tick_params(labelsize=7)
    for ax in axes[1]:
        ax.set_xlabel("time (s)", fontsize=8)
    fig.suptitle(f"actions of {n} episodes ({Path(store_path).name})", fontsize=10)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
