"""Expert demonstrations into the episode store, end to end, including a killed collector."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np

from dexfruit.cli import main
from dexfruit.data import EpisodeStore, store_info, validate_store

ARGS = ["--fruit", "tomato", "--size", "small", "--image-size", "32", "--tactile-size", "32"]


def test_collect_writes_successful_demos_with_their_metadata(tmp_path, capsys):
    out = tmp_path / "tomato.zarr"
    assert (
        main(
            [
                "collect",
                *ARGS,
                "--episodes",
                "2",
                "--seed",
                "5",
                "--out",
                str(out),
                "--no-progress",
                "--json",
            ]
        )
        == 0
    )
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] == 2 and summary["success_rate"] == 1.0
    assert main(["data", "info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert {"episodes", "frames", "keys"} <= set(info)
    assert {
        "wrist_rgb",
        "tactile_left",
        "tactile_right",
        "pose",
        "action",
        "contact_energy",
    } <= set(info["keys"])
    with EpisodeStore.open(out) as store:
        assert store.attrs["fruit"] == "tomato"
        ep = store.get_episode(0)
        # The expert touched the fruit: energy crosses tau while the gripper holds it.
        assert ep["contact_energy"].max() > 500 and ep["contact_energy"][0].max() < 200
        # The action is the commanded target: the recorded pose follows it.
        assert np.abs(ep["action"][:, :3] - ep["pose"][:, :3]).max() < 0.05
        assert ep["is_success"][-1]


def test_a_killed_collector_keeps_finished_episodes_and_resumes(tmp_path):
    out = tmp_path / "killed.zarr"
    cmd = [
        sys.executable,
        "-m",
        "dexfruit.cli",
        "collect",
        *ARGS,
        "--episodes",
        "20",
        "--out",
        str(out),
        "--no-progress",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    episodes = 0
    while time.time() < deadline and episodes < 2:
        time.sleep(0.3)
        try:
            episodes = store_info(out)["episodes"]
        except Exception:  # not created yet
            continue
    time.sleep(0.7)  # die somewhere inside the next episode
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert episodes >= 2
    validate_store(out, require_episodes=True)
    with EpisodeStore.open(out) as store:
        kept = store.n_episodes
        seeds = list(store.episode_seed)
        first = store.get_episode(0)["pose"].copy()
    assert kept >= 2
    # Resume: the same command asks for one more episode and continues after the last seed.
    assert (
        main(["collect", *ARGS, "--episodes", str(kept + 1), "--out", str(out), "--no-progress"])
        == 0
    )
    with EpisodeStore.open(out) as store:
        assert store.n_episodes == kept + 1
        assert list(store.episode_seed[:kept]) == seeds
        assert store.episode_seed[-1] > max(seeds)
        np.testing.assert_array_equal(store.get_episode(0)["pose"], first)
