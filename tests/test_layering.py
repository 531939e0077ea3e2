"""The subpackages depend one way (policy and FruitSplat never import the simulator), and
no module depends on itself through others."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import dexfruit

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


IMPORT_EACH_ALONE = """
import importlib, pkgutil, sys
import dexfruit
names = [i.name for i in pkgutil.walk_packages(dexfruit.__path__, "dexfruit.")]
failed = []
for name in names:
    for loaded in [m for m in sys.modules if m.startswith("dexfruit.")]:
        del sys.modules[loaded]
    try:
        importlib.import_module(name)
    except Exception as err:
        failed.append(f"{name}: {type(err).__name__}: {err}")
print(len(names))
print("\\n".join(failed))
"""


def test_every_module_imports_first() -> None:
    """Each module imports into an interpreter holding no other DexFruit module, so an
    import circle cannot hide behind the order in which the package happens to load."""
    done = subprocess.run([sys.executable, "-c", IMPORT_EACH_ALONE], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    count, *failures = done.stdout.strip().splitlines()
    assert int(count) > 40
    assert not failures, "\n".join(failures)


def _imports(path: Path, module: str, modules: set[str]) -> set[str]:
    """DexFruit modules that `path` imports anywhere, function bodies included."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parts, *([node.module] if node.module else [])])
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)
    return {name for name in found & modules if name != module}


def _graph() -> dict[str, set[str]]:
    """Every DexFruit module -> the DexFruit modules it imports (function bodies included)."""
    source = Path(dexfruit.__file__).parent.parent
    files = {
        ".".join(p.relative_to(source).with_suffix("").parts).removesuffix(".__init__"): p
        for p in source.joinpath("dexfruit").rglob("*.py")
    }
    return {m: _imports(p, m, set(files)) for m, p in files.items()}


def test_the_robot_interface_knows_the_simulator_only_through_its_adapter() -> None:
    """Recording and deployment code above `dexfruit.robot` cannot tell the simulator from
    the xArm, and the libraries below it (policy, data, FruitSplat) know no robot."""
    graph = _graph()
    for module, imports in graph.items():
        if module.startswith("dexfruit.robot") and module != "dexfruit.robot.sim_robot":
            assert not {i for i in imports if i.startswith("dexfruit.sim")}, module
        if module.startswith(("dexfruit.policy", "dexfruit.data", "dexfruit.fruitsplat")):
            assert not {
                i for i in imports if i.startswith(("dexfruit.robot", "dexfruit.runtime"))
            }, module
        if module.startswith("dexfruit.runtime"):  # the loops drive robots, not the world
            assert not {i for i in imports if i.startswith("dexfruit.sim")}, module
    # the policy server loads a policy; its client, on a robot PC without a GPU, needs none
    assert {i for i in graph["dexfruit.runtime.server"] if i.startswith("dexfruit.policy")}
    assert not {
        i for i in graph["dexfruit.runtime.policy_client"] if i.startswith("dexfruit.policy")
    }
    # recording writes the episode store through the robot interface, like `collect`
    assert {"dexfruit.data.store", "dexfruit.robot.interface"} <= graph["dexfruit.runtime.record"]


HARDWARE_STAYS_LIGHT = """
import sys
import dexfruit.robot.cameras, dexfruit.robot.teleop
heavy = ("torch", "mujoco", "dexfruit.sim", "dexfruit.policy")
print(",".join(sorted(m for m in heavy if m in sys.modules)))
"""


def test_the_cameras_and_teleoperators_load_no_torch_simulator_or_policy() -> None:
    """They run on the robot PC beside the arm, which may have neither a GPU nor MuJoCo."""
    done = subprocess.run(
        [sys.executable, "-c", HARDWARE_STAYS_LIGHT], capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "", f"the hardware modules import {done.stdout.strip()}"


def test_the_xarm_adapter_knows_neither_the_simulator_nor_the_policy() -> None:
    """The hardware adapter talks only to the robot interface, the safety config, the shared
    image resize and the SDK: what runs on the robot PC when the policy runs elsewhere."""
    banned = ("dexfruit.sim", "dexfruit.policy")
    assert not {i for i in _graph()["dexfruit.robot.xarm"] if i.startswith(banned)}
    loaded = "import sys, dexfruit.robot.xarm; print(','.join(sys.modules))"
    done = subprocess.run([sys.executable, "-c", loaded], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    modules = done.stdout.strip().split(",")  # what it loads, transitively
    assert not [m for m in modules if m.startswith(banned)]


def test_no_import_circle_even_inside_functions() -> None:
    """A circle closed by an import inside a function still imports today, and breaks the
    day someone moves that import to the top: the static graph must be acyclic."""
    graph = _graph()
    done: set[str] = set()

    def visit(module: str, path: list[str]) -> None:
        if module in path:
            raise AssertionError(
                "import circle: " + " -> ".join([*path[path.index(module) :], module])
            )
        if module not in done:
            for dependency in sorted(graph[module]):
                visit(dependency, [*path, module])
            done.add(module)

    for module in sorted(graph):
        visit(module, [])


HELP_STAYS_LIGHT = """
import sys
from dexfruit.cli import build_parser
build_parser()
print(",".join(sorted(m for m in ("torch", "mujoco", "zarr", "cv2") if m in sys.modules)))
"""


def test_the_command_line_is_built_without_the_heavy_libraries() -> None:
    """The options are made from the config dataclasses (`dexfruit.options`), so the
    modules that hold them must not load torch, MuJoCo or zarr: `dexfruit --help` and a
    typo in an option answer at once."""
    done = subprocess.run([sys.executable, "-c", HELP_STAYS_LIGHT], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "", f"building the parser imports {done.stdout.strip()}"
