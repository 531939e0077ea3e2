"""One process can render with MuJoCo and then build a torch optimiser (LLVM clash guard)."""

import subprocess
import sys

SCRIPT = """
import mujoco
import dexfruit.sim  # imports triton before any Mesa GL context exists
model = mujoco.MjModel.from_xml_string("<mujoco/>")
mujoco.Renderer(model, 8, 8).render()
import torch
torch.optim.Adam([torch.nn.Parameter(torch.zeros(3))])
print("ok")
"""


def test_rendering_then_training_in_one_process() -> None:
    # Without the guard in dexfruit.sim this segfaults (exit -11) inside `import triton`.
    done = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "ok"
