"""The layers of DESIGN.md, checked on the import graph of the package's source.

Every ``import`` and ``from ... import`` counts, at module level or inside a function, including
relative imports. Two checks: the controller side (the control loop, the controller, the robot
I/O) reaches no emulator-side or simulator module, not even transitively; and every package
imports only the packages it may (imports point down).
"""

from __future__ import annotations

import ast
from collections import deque
from pathlib import Path

import pytest

from tests.paths import ROOT

#: the controller's side: what runs against the physical robot (a script's session included)
CONTROLLER_SIDE = ("snake_hil.control", "snake_hil.robot", "snake_hil.loop", "snake_hil.run_setup", "snake_hil.api")
#: what the controller's side must never load
DEVICE_SIDE = ("snake_hil.emulator", "snake_hil.sim")

#: package -> the packages it may import (its own included); top-level composition modules may import anything
ALLOWED: dict[str, set[str]] = {
    "config": set(),
    "clock": set(),
    "scheduling": set(),
    "serial_port": set(),
    "ports": {"serial_port"},
    "can_loopback": set(),
    "buses": set(),
    "model": {"config"},
    "reference": {"config", "model"},
    "wire": {"config", "buses"},
    "scenario": {"config", "model", "reference"},
    "control": {"config", "model", "reference", "scenario"},
    "sim": {"config", "model", "wire", "scenario", "runs"},
    "runs": {"model"},
    "recording": {"model", "wire", "runs"},
    "run_setup": {"config", "model", "reference", "scenario", "control"},
    "robot": {"config", "clock", "model", "reference", "wire", "ports", "scenario", "control", "run_setup",
              "scheduling", "buses"},
    # the emulated-robot builder sits above the plant (DESIGN.md): emulator.robot composes the two
    "emulator": {"config", "clock", "model", "reference", "wire", "ports", "scenario", "sim", "run_setup",
                 "buses"},
    "loop": {"config", "model", "reference", "scenario", "control", "run_setup", "runs", "robot", "recording",
             "scheduling"},
    "ground_truth": {"model", "runs"},
}
TOP = {"api", "run_modes", "cli", "plant_process", "plots", "pytest_plugin", "sweeps", "conformance", "calibration",
       "__init__"}


def module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def import_graph(root: Path, package: str = "snake_hil") -> dict[str, set[str]]:
    """Module -> the modules of ``package`` it imports anywhere in its source."""
    modules = {module_name(root, p): p for p in (root / package).rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        is_package = path.name == "__init__.py"
        targets: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import):
                targets.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # relative: resolve against this module's package
                    base = name.split(".") if is_package else name.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    origin = ".".join(base + ([node.module] if node.module else []))
                else:
                    origin = node.module or ""
                targets.add(origin)
                targets.update(f"{origin}.{alias.name}" for alias in node.names)  # submodules
        graph[name] = {t for t in targets if t in modules}
    return graph


def inside(module: str, prefixes: tuple[str, ...]) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def reaching(graph: dict[str, set[str]], sources: tuple[str, ...], forbidden: tuple[str, ...]) -> list[list[str]]:
    """Import chains from a source module to a forbidden one (the shortest for each source)."""
    chains = []
    for start in sorted(m for m in graph if inside(m, sources)):
        previous: dict[str, str | None] = {start: None}
        queue = deque([start])
        while queue:
            module = queue.popleft()
            if inside(module, forbidden):
                chain = [module]
                while (before := previous[chain[-1]]) is not None:
                    chain.append(before)
                chains.append(chain[::-1])
                break
            for target in sorted(graph[module]):
                if target not in previous:
                    previous[target] = module
                    queue.append(target)
    return chains


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    found = []
    for module, targets in sorted(graph.items()):
        layer = module.split(".")[1] if "." in module else "__init__"
        if layer in TOP:
            continue
        allowed = ALLOWED[layer] | {layer}
        found += [f"{module} -> {t}" for t in sorted(targets) if t.split(".")[1] not in allowed]
    return found


def test_the_controller_side_never_reaches_emulator_or_simulator_code() -> None:
    graph = import_graph(ROOT)
    assert len(graph) > 50
    assert any(inside(m, CONTROLLER_SIDE) for m in graph)
    assert reaching(graph, CONTROLLER_SIDE, DEVICE_SIDE) == []


def test_imports_point_down() -> None:
    graph = import_graph(ROOT)
    assert {m.split(".")[1] for m in graph if "." in m} <= set(ALLOWED) | TOP  # every package has a rule
    assert upward_imports(graph) == []


def write(root: Path, files: dict[str, str]) -> None:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


def test_the_check_finds_a_deliberate_violation(tmp_path: Path) -> None:
    write(tmp_path, {
        "snake_hil/__init__.py": "",
        "snake_hil/robot/__init__.py": "",
        "snake_hil/robot/io.py": "def late():\n    from snake_hil.emulator.dynamixel import bus\n",
        "snake_hil/robot/mocap.py": "from . import helper\n",
        "snake_hil/robot/helper.py": "import snake_hil.scenario.sections\n",
        "snake_hil/scenario/__init__.py": "",
        "snake_hil/scenario/sections.py": "from ..sim import world\n",
        "snake_hil/emulator/__init__.py": "",
        "snake_hil/emulator/dynamixel/__init__.py": "",
        "snake_hil/emulator/dynamixel/bus.py": "",
        "snake_hil/sim/__init__.py": "",
        "snake_hil/sim/world.py": "",
    })
    graph = import_graph(tmp_path)
    chains = reaching(graph, ("snake_hil.robot",), DEVICE_SIDE)
    assert ["snake_hil.robot.io", "snake_hil.emulator.dynamixel"] in chains  # a function-local import
    assert ["snake_hil.robot.mocap", "snake_hil.robot.helper", "snake_hil.scenario.sections",
            "snake_hil.sim"] in chains  # relative imports, found through a neutral module
    assert "snake_hil.scenario.sections -> snake_hil.sim.world" in upward_imports(graph)


@pytest.mark.slow
@pytest.mark.parametrize("module", ["snake_hil.robot.io", "snake_hil.loop", "snake_hil.cli"])
def test_a_controller_process_loads_no_physics(module: str) -> None:
    """A robot-mode process (its command line parsed, every run mode registered) loads no simulator
    and no emulator (before: the CLI imported the emulated chain to register its port schemes)."""
    import subprocess
    import sys

    code = (f"import sys, {module}, snake_hil.cli; snake_hil.cli.parser(); "
            "bad = sorted(m for m in sys.modules\n"
            "             if m.startswith(('pybullet', 'snake_hil.sim', 'snake_hil.emulator')))\n"
            "assert not bad, bad")
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
