"""Run modes by name: the registry the command line reads."""

from __future__ import annotations

import re

import pytest

from snake_hil import run_modes
from snake_hil.cli import main


def test_the_six_modes_are_registered_in_order() -> None:
    assert list(run_modes.modes()) == ["kinematic", "direct", "lockstep", "realtime", "robot", "hil"]
    assert [name for name, mode in run_modes.modes().items() if mode.on_the_wire] == ["realtime", "robot"]
    with pytest.raises(KeyError, match="no run mode 'fast'"):
        run_modes.get("fast")


def test_a_registered_mode_is_offered_by_the_command_line(capsys: pytest.CaptureFixture[str]) -> None:
    calls = []
    mode = run_modes.register(run_modes.RunMode("probe-test", "a mode of this test's own",
                                        lambda scenario, setup, options: calls.append(scenario) or None))
    try:
        with pytest.raises(SystemExit):
            main(["run", "--help"])
        text = re.sub(r"-\s+", "-", " ".join(capsys.readouterr().out.split()))  # argparse wraps at hyphens
        assert "probe-test: a mode of this test's own" in text
    finally:
        run_modes._MODES.pop(mode.name)


def test_every_mode_names_a_steps_function_of_its_own_module_imported_only_on_use() -> None:
    """The table is the one place a mode is named: each entry's ``module:function`` exists and
    gives a run a script can step (RunSteps), and every module of the package with a ``steps`` is
    in the table."""
    import importlib
    import pkgutil
    import typing
    from pathlib import Path

    from snake_hil.loop import RunSteps

    assert all(mode.steppable for mode in run_modes.modes().values())
    targets = {mode.target for mode in run_modes.modes().values()}
    for target in targets:
        assert isinstance(target, str)
        module, _, function = target.partition(":")
        steps = getattr(importlib.import_module(module), function)
        assert typing.get_type_hints(steps)["return"] is RunSteps  # a script can step it
    package = Path(run_modes.__file__).parent
    with_steps = {f"snake_hil.run_modes.{m.name}:steps" for m in pkgutil.iter_modules([str(package)])
                  if hasattr(importlib.import_module(f"snake_hil.run_modes.{m.name}"), "steps")}
    assert with_steps == targets
