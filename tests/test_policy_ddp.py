"""Multi-process training (the path `accelerate launch` takes on several GPUs), on 2 CPUs.

torchrun starts two processes on the tiny store of test_policy.py; they must train as one
data-parallel run (gloo on the CPU), not as two runs writing the same folder.
"""

from __future__ import annotations

import csv
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
from test_policy import _episode, _obs_history, store_path, tiny_config  # noqa: F401

from dexfruit.policy.dataset import PolicyDataset
from dexfruit.policy.inference import Policy
from dexfruit.policy.train import DDP_SIZE_ONE_STRIDE_WARNING

BATCH = 8
SETTINGS = {"batch_size": BATCH, "horizon": 16, "n_action_steps": 8}
"""At horizon 16 DDP's stride false alarm on 1x1 kernels fired every step before it was
filtered; the test checks it no longer reaches the user."""


def test_two_processes_train_one_run(store_path: str, tmp_path: Path) -> None:  # noqa: F811
    out = tmp_path / "run"
    script = tmp_path / "train_ddp.py"
    script.write_text(
        "import sys\n"
        f"sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
        "from test_policy import tiny_config\n"
        "from dexfruit.policy.train import train\n"
        f"config = tiny_config(epochs=2, **{SETTINGS!r})\n"
        f"last = train(config, {store_path!r}, {str(out)!r}, progress=False)\n"
        # One write per process: print's separate writes of its parts interleaved.
        "sys.stdout.write(f'finished {last.name}\\n')\n"
    )
    env = os.environ | {"OMP_NUM_THREADS": "1"}
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone"]
    result = subprocess.run(
        [*command, "--nproc_per_node", "2", str(script)],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert "Grad strides" not in result.stderr
    assert result.stdout.count("finished last") == 2  # both processes ran to the end
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["epoch"]) for r in rows] == [1, 2]  # one writer, not one row per process
    # Each process took its shard of the batches: half the steps of a one-process epoch.
    batches = len(PolicyDataset(store_path, tiny_config(**SETTINGS), "train")) // BATCH
    assert batches >= 2
    assert int(rows[0]["step"]) == batches // 2
    policy = Policy.load(out)
    episode, refs = _episode(0)
    chunk = policy.predict(_obs_history(episode, refs, [0, 1]))
    assert np.all(np.isfinite(chunk)) and chunk.shape[-1] == episode["action"].shape[-1]


def test_only_size_one_stride_warnings_are_silenced() -> None:
    """The filter hides the 1x1-kernel false alarm but lets any other mismatch through."""
    head = (
        "Grad strides do not match bucket view strides. This may indicate grad was not "
        "created according to the gradient layout contract, or that the param's strides "
        "changed since DDP was constructed.  This is not an error, but may impair performance.\n"
    )
    size_one = head + "grad.sizes() = [64, 128, 1], strides() = [128, 1, 1]\n"
    size_one += "bucket_view.sizes() = [64, 128, 1], strides() = [128, 1, 128]"
    real = head + "grad.sizes() = [64, 128, 5], strides() = [5, 320, 1]\n"
    real += "bucket_view.sizes() = [64, 128, 5], strides() = [640, 5, 1]"
    with warnings.catch_warnings(record=True) as shown:
        warnings.simplefilter("always")
        warnings.filterwarnings("ignore", message=DDP_SIZE_ONE_STRIDE_WARNING)
        warnings.warn(size_one, UserWarning, stacklevel=1)
        warnings.warn(real, UserWarning, stacklevel=1)
    assert [str(w.message) for w in shown] == [real]
