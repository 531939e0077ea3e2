"""The subpackages depend one way: policy and FruitSplat never import the simulator."""

import subprocess
import sys

import pytest

CHECK = """
import sys, importlib, pkgutil
import {package} as root
for info in pkgutil.walk_packages(root.__path__, root.__name__ + "."):
    importlib.import_module(info.name)
bad = sorted(m for m in sys.modules if m.startswith(("dexfruit.sim", "mujoco")))
print(",".join(bad))
"""


@pytest.mark.parametrize("package", ["dexfruit.policy", "dexfruit.fruitsplat"])
def test_package_does_not_import_the_simulator(package: str) -> None:
    done = subprocess.run(
        [sys.executable, "-c", CHECK.format(package=package)], capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "", f"{package} imports {done.stdout.strip()}"
