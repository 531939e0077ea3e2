"""Each pytest-xdist worker gets one core: one OpenMP / torch thread, also in subprocesses."""

import os

if os.environ.get("PYTEST_XDIST_WORKER"):
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)
