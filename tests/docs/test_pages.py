"""Every command, script and TOML file the docs show is run, in page order, as a reader would.

One test per page (and the README), in a scratch folder of its own holding the repository's
scenarios/, bus/, urdf/, examples/, foxglove/ and tests/, with this environment's ``snake-hil``,
``python`` and ``pytest`` first on PATH. What a reader's run and the test's differ in, and
nothing else:

- runs are shortened: ``snake-hil run``/``hil``/``drive``/``sweep`` longer than 10 s (by their
  ``--duration`` or their scenario's) get ``--duration 0.5``, ``sweep`` also ``--seeds 1``, and
  they draw no figures (``--no-plots``: drawing them is ``snake-hil plot``'s, tested as such);
  ``snake-hil calibrate`` evaluates a few plants (``--budget 4 --windows 4 --window 0.5 --no-plots``);
  ``make demo`` runs with ``DEMO_ARGS`` doing the same;
- ``export SNAKE_HIL_PORT=... SNAKE_HIL_MOCAP=...`` (the real robot's port and Motive host) starts
  an emulated robot instead (``snake-hil plant``: a pty and a NatNet server on loopback) and points
  the variables at it; ``SNAKE_HIL_CAN`` likewise, with the emulated CANopen drives;
- a command ending in `` &`` is a service: started, waited for until it prints its first line
  (``plant ready`` for a plant), stopped at the end of its block;
- a command the suite runs exactly so elsewhere (``RUN_ELSEWHERE``: ``pytest examples/...``) is
  not run twice, unless the page pointed it at a robot;
- a ``needs-display`` block without a display must refuse cleanly (exit status 2, naming the display).

``snake-hil`` commands with no shell syntax run in the test's process through
``snake_hil.cli.main`` (what the console script calls); the rest, ``.venv/bin/snake-hil`` among
them, in bash. A command must exit 0; a ``python`` block is a script that must exit 0; a ``toml`` block must load
(with ``:caption: FILE`` it is written to FILE first, for the commands after it).
"""

from __future__ import annotations

import contextlib
import math
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import tomllib
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.docs.pages import ROOT, Block, blocks, pages
from tests.models import models_kept

#: the repository's folders a reader's commands name, linked into each page's scratch folder
LINKED = ("scenarios", "bus", "urdf", "examples", "foxglove", "tests")
#: a guard against a command that hangs, never a timing assertion
GUARD_S = 300.0
#: the commands CI runs itself, which a page may only show as text
CI_COMMANDS = re.compile(r"^make (test|check|lint|docs|bench)\b")
RUN_COMMAND = re.compile(r"^(?:[A-Z_]+=\S+ )*(?:\.venv/bin/)?snake-hil (?:-v )?(?:run|hil|drive|sweep)\b")
ROBOT_VARIABLES = {"SNAKE_HIL_PORT": "dynamixel", "SNAKE_HIL_CAN": "canopen"}
BIN = Path(sys.executable).parent

README = ROOT / "README.md"


def _commands(page: Path) -> list[str]:
    return [command for block in blocks(page) if block.language == "console" for command in block.commands()]


#: the pages whose blocks run; the README's commands are the tutorial's first page's, which runs them
PAGES = [page for page in pages() if blocks(page) and page != README]


#: a run of at most this long runs as written; a longer one is cut to SHORT_S [s]
KEPT_S = 10.0
SHORT_S = 0.5


def _duration(command: str, cwd: Path | None) -> float:
    """How long a run command runs: its --duration, else its scenario's [run] duration."""
    given = re.search(r"\s--duration[ =](\S+)", command)
    if given:
        return float(given.group(1))
    scenario = re.search(r"\s(\S+\.toml)\b", command)
    if scenario is None or cwd is None or not (cwd / scenario.group(1)).is_file():
        return math.inf
    data = tomllib.loads((cwd / scenario.group(1)).read_text(encoding="utf-8"))
    return float(data.get("run", {}).get("duration", 100.0))


def shortened(command: str, cwd: Path | None = None) -> str:
    """The command as the test runs it: a run longer than KEPT_S cut to SHORT_S, sweeps of one
    seeds (``make demo``'s run folder in ``cwd``)."""
    if command.startswith("make demo"):
        # -o: the environment is this one, as installed (never reinstalled under a running suite)
        return (f"make -C {ROOT} -o .venv/.installed-stamp demo "
                f'DEMO_ARGS="--duration {SHORT_S:g} --out {cwd or Path.cwd()}/runs --no-plots"')
    head, bar, tail = command.partition(" | ")
    if re.match(r"^(?:[A-Z_]+=\S+ )*snake-hil calibrate\b", head):  # a few plants on short windows
        for option, value in (("--budget", "4"), ("--windows", "4"), ("--window", "0.5")):
            head = re.sub(rf"\s{option}[ =]\S+", "", head) + f" {option} {value}"
        return head + ("" if " --no-plots" in head else " --no-plots") + (f" {bar.strip()} {tail}" if bar else "")
    if not RUN_COMMAND.match(head):
        return command
    if _duration(head, cwd) > KEPT_S:
        head = re.sub(r"\s--duration[ =]\S+", "", head) + f" --duration {SHORT_S:g}"
    if re.match(r"^(?:[A-Z_]+=\S+ )*snake-hil sweep\b", head):  # one worker: the suite's own fill the cores
        head = re.sub(r"\s--seeds[ =]\S+", "", head) + " --seeds 1"
        if " --workers" not in head and " --address" not in head:
            head += " --workers 1"
    if " --no-plots" not in head and " --dry-run" not in head:
        head += " --no-plots"  # the figures: tests/cli/test_cli.py draws them
    return head + (f" {bar.strip()} {tail}" if bar else "")


class Services:
    """The processes a page started (services and emulated robots), each in its own session,
    stopped by SIGTERM (then SIGKILL) at the end of its block or page."""

    def __init__(self) -> None:
        self.running: list[tuple[subprocess.Popen[str], threading.Thread]] = []

    def start(self, command: str, cwd: Path, env: dict[str, str], ready: str | None = None) -> list[str]:
        process = subprocess.Popen(["bash", "-c", f"exec {command}"], cwd=cwd, env=env, text=True,
                                   stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
        output: list[str] = []
        lines: queue.Queue[str | None] = queue.Queue()

        def drain() -> None:
            assert process.stdout is not None
            for line in process.stdout:
                output.append(line)
                lines.put(line)
            lines.put(None)

        reader = threading.Thread(target=drain, daemon=True)
        reader.start()
        self.running.append((process, reader))
        while True:
            try:
                line = lines.get(timeout=GUARD_S)
            except queue.Empty:
                raise AssertionError(f"{command!r} printed nothing in {GUARD_S:g} s") from None
            if line is None:
                raise AssertionError(f"{command!r} ended before it was ready:\n{''.join(output)}")
            if ready is None or ready in line:
                return output

    def stop(self) -> None:
        while self.running:
            process, reader = self.running.pop()
            if process.poll() is None:
                os.killpg(process.pid, signal.SIGTERM)
                try:
                    process.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    os.killpg(process.pid, signal.SIGKILL)
                    process.wait()
            with contextlib.suppress(ProcessLookupError):  # what the service started goes with it
                os.killpg(process.pid, signal.SIGKILL)
            reader.join(timeout=30)  # at the end of its output, then the pipe is closed
            if process.stdout is not None:
                process.stdout.close()


def emulated_robot(bus: str, cwd: Path, env: dict[str, str], services: Services) -> dict[str, str]:
    """An emulated robot for the variables of an ``export`` that names the real one."""
    wiring = ["--bus", str(ROOT / "bus/sim6_canopen.toml")] if bus == "canopen" else []
    output = services.start(" ".join(["snake-hil plant --mocap-port 0", *wiring]), cwd, env, ready="plant ready")
    match = re.search(r"port (\S+) mocap (\S+)", output[-1])
    assert match, output
    variable = "SNAKE_HIL_CAN" if bus == "canopen" else "SNAKE_HIL_PORT"
    # the emulated robot answers when this shared machine schedules it: the checks of a lab's
    # adapter timing (tests/robot_check) are not its to pass
    return {variable: match.group(1), "SNAKE_HIL_MOCAP": match.group(2), f"{variable}_EMULATED": "1"}


def export(command: str, cwd: Path, env: dict[str, str], services: Services) -> None:
    assignments = dict(item.split("=", 1) for item in command.split()[1:])
    for variable, bus in ROBOT_VARIABLES.items():
        if variable in assignments:
            assignments.pop("SNAKE_HIL_MOCAP", None)
            assignments.pop(variable)
            env.update(emulated_robot(bus, cwd, env, services))
    env.update(assignments)


#: commands a page shows that the suite already runs, exactly so, elsewhere: not run twice
RUN_ELSEWHERE = {
    "pytest tests/robot_check -rs": "the suite itself: tests/robot_check is one of its folders",
    "pytest examples/test_my_robot.py":
        "tests/examples/test_examples.py::test_the_pytest_examples_pass_against_the_emulated_robot",
    "pytest examples/test_watchdog_pytest.py":
        "tests/examples/test_examples.py::test_the_pytest_examples_pass_against_the_emulated_robot",
}


def run_console(block: Block, cwd: Path, env: dict[str, str], services: Services) -> None:
    try:
        _run_commands(block, cwd, env, services)
    finally:  # the emulated robot an export started ends with the block: so do its variables
        for name in [name for name in env if name.startswith(tuple(ROBOT_VARIABLES)) or name == "SNAKE_HIL_MOCAP"]:
            env.pop(name)


def _run_commands(block: Block, cwd: Path, env: dict[str, str], services: Services) -> None:
    display_needed = "needs-display" in block.options.get("class", "")
    for command in block.commands():
        assert not CI_COMMANDS.match(command), f"{block.where}: {command!r} is CI's own: show it as text"
        if command in RUN_ELSEWHERE and not any(name in env for name in ROBOT_VARIABLES):
            continue
        if command.startswith("export "):
            export(command, cwd, env, services)
            continue
        if command.endswith("&"):
            services.start(shortened(command[:-1].strip()), cwd, env,
                           ready="plant ready" if command.startswith("snake-hil plant") else None)
            continue
        shown = shortened(command, cwd)
        if IN_PROCESS.match(shown):  # this worker's threads stay off the real-time policy
            done = in_process(shown, cwd, {**env, "SNAKE_HIL_RT": "off"})
            if done.returncode == 130:  # a Ctrl-C of the test run, which main turned into an exit status
                raise KeyboardInterrupt
        else:
            done = subprocess.run(["bash", "-c", shown], cwd=cwd, env=env, capture_output=True, text=True,
                                  timeout=GUARD_S)
        output = f"{block.where}: {shown}\n--- stdout\n{done.stdout[-4000:]}\n--- stderr\n{done.stderr[-4000:]}"
        if display_needed and not env.get("DISPLAY"):
            assert done.returncode == 2, output
            assert "display" in done.stderr, output
        else:
            assert done.returncode == 0, output


#: a plain ``snake-hil`` command (no pipe, redirection or substitution): run in this process through
#: snake_hil.cli.main, the console script's function, which spares the interpreter's start and the
#: libraries' import per command (the commands written `.venv/bin/snake-hil` run the script itself)
IN_PROCESS = re.compile(r"^snake-hil (?!.*[|<>;&`]|.*\$\()")


def in_process(command: str, cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    """``command`` through :func:`snake_hil.cli.main` in ``cwd`` with ``env``: its variables
    expanded and its globs matched as the shell would; the signal handlers, the environment, the
    servo models known and the working directory put back after it."""
    import contextlib
    import glob
    import io
    import shlex
    import string

    from snake_hil.cli import main

    words = [string.Template(word).safe_substitute(env) for word in shlex.split(command)]
    argv: list[str] = []
    for word in words[1:]:
        matched = sorted(glob.glob(word, root_dir=cwd)) if any(c in word for c in "*?[") else []
        argv.extend(matched or [word])
    out, err = io.StringIO(), io.StringIO()
    handlers = {number: signal.getsignal(number) for number in (signal.SIGINT, signal.SIGTERM)}
    hung = threading.Event()

    def interrupt() -> None:  # a command that hangs is stopped as Ctrl-C would (the safe stop), and fails
        hung.set()
        signal.pthread_kill(threading.main_thread().ident or 0, signal.SIGINT)

    guard = threading.Timer(GUARD_S, interrupt)
    guard.daemon = True
    saved = dict(os.environ)
    os.environ.clear()
    os.environ.update(env)
    try:  # (a wiring's `models` folder joins the process's models: models_kept takes it out again)
        with contextlib.chdir(cwd), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), models_kept():
            guard.start()
            try:
                code = main(argv)
            except SystemExit as exit_:  # argparse's usage errors
                code = exit_.code if isinstance(exit_.code, int) else 2
            finally:
                guard.cancel()
    finally:
        os.environ.clear()
        os.environ.update(saved)
        for number, handler in handlers.items():
            signal.signal(number, handler)
    if hung.is_set():
        raise AssertionError(f"{command!r} did not end within {GUARD_S:g} s:\n{err.getvalue()[-4000:]}")
    return subprocess.CompletedProcess(words, code, out.getvalue(), err.getvalue())


def load_toml(block: Block, cwd: Path) -> None:
    """A block of TOML loads as what it is: a wiring file, a servo model, a scenario or a fragment."""
    from snake_hil.scenario.loading import scenario_from_dict
    from snake_hil.wire.dynamixel.control_table import model_from_toml
    from snake_hil.wire.wiring import load_any_wiring

    data = tomllib.loads(block.text)
    name = block.options.get("caption") or f"block_{block.line}.toml"
    path = cwd / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(block.text, encoding="utf-8")
    if "control_table" in data:
        model_from_toml(data, block.where)
    elif {"bus", "servo", "drive"} & set(data):
        with models_kept():  # a wiring's `models` folder joins this process's models: only for the check
            load_any_wiring(path)
    else:
        if "spec" not in data:  # a fragment: its sections in the smallest scenario
            data = {"spec": 1, **data}
            data.setdefault("robot", {}).setdefault("n", 6)
        scenario_from_dict(data, block.where)
    if "caption" not in block.options:
        path.unlink()


@pytest.fixture
def scratch(tmp_path: Path) -> Path:
    for name in LINKED:
        (tmp_path / name).symlink_to(ROOT / name)
    (tmp_path / ".venv").symlink_to(BIN.parent)  # the pages' .venv/bin/snake-hil: this environment's
    return tmp_path


@pytest.fixture
def services() -> Iterator[Services]:
    started = Services()
    try:
        yield started
    finally:
        started.stop()


@pytest.mark.slow
@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_every_block_of_the_page_runs(page: Path, scratch: Path, services: Services) -> None:
    env = {name: value for name, value in os.environ.items() if not name.startswith("SNAKE_HIL_")}  # a lab's shell
    env.update(PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}", MPLBACKEND="Agg")
    for index, block in enumerate(blocks(page)):
        if block.language == "toml":
            load_toml(block, scratch)
        elif block.language == "python":
            script = scratch / f"block_{index}.py"
            script.write_text(block.text, encoding="utf-8")
            done = subprocess.run([sys.executable, script.name], cwd=scratch, env=env, capture_output=True,
                                  text=True, timeout=GUARD_S)
            assert done.returncode == 0, f"{block.where}:\n{done.stdout[-4000:]}\n{done.stderr[-4000:]}"
        else:
            run_console(block, scratch, env, services)
            services.stop()  # a block's services end with it


def test_every_command_of_the_readme_is_run_on_a_docs_page() -> None:
    readme = _commands(README)
    assert readme  # the README shows its commands ...
    shown = {command for page in PAGES for command in _commands(page)}
    assert [command for command in readme if command not in shown] == []  # ... and a page runs each
    assert [block.language for block in blocks(README)] == ["console"] * len(blocks(README))


def test_the_commands_run_elsewhere_are_run_there() -> None:
    for command, where in RUN_ELSEWHERE.items():
        if where.startswith("the suite itself"):
            assert (ROOT / command.split()[1]).is_dir()
            continue
        test_file, _, name = where.partition("::")
        source = (ROOT / test_file).read_text(encoding="utf-8")
        assert f"def {name}(" in source, where
        assert "str(EXAMPLES)" in source  # that test runs every example test file, this one among them
        assert (ROOT / command.split()[1]).is_file()


def test_the_harness_shortens_long_runs_and_leaves_the_rest(tmp_path: Path) -> None:
    (tmp_path / "short.toml").write_text("spec = 1\n[robot]\nn = 6\n[run]\nduration = 6.0\n")
    (tmp_path / "long.toml").write_text("spec = 1\n[robot]\nn = 6\n")
    assert shortened("snake-hil run long.toml --duration 30 --mode lockstep", tmp_path) == \
        "snake-hil run long.toml --mode lockstep --duration 0.5 --no-plots"
    assert shortened("snake-hil run long.toml --mode lockstep", tmp_path) == \
        "snake-hil run long.toml --mode lockstep --duration 0.5 --no-plots"
    assert shortened("snake-hil hil short.toml --mode lockstep", tmp_path) == \
        "snake-hil hil short.toml --mode lockstep --no-plots"
    assert shortened("snake-hil run long.toml --duration 5 --no-plots", tmp_path) == \
        "snake-hil run long.toml --duration 5 --no-plots"
    assert shortened("snake-hil sweep long.toml short.toml --seeds 20 --mode lockstep", tmp_path) == \
        "snake-hil sweep long.toml short.toml --mode lockstep --duration 0.5 --seeds 1 --workers 1 --no-plots"
    assert shortened("snake-hil trace runs/x --id 3 | tail -2") == "snake-hil trace runs/x --id 3 | tail -2"
    assert shortened("snake-hil check --keys") == "snake-hil check --keys"
    assert shortened("SNAKE_HIL_MODELS=models snake-hil run long.toml", tmp_path) == \
        "SNAKE_HIL_MODELS=models snake-hil run long.toml --duration 0.5 --no-plots"
    assert shortened("snake-hil calibrate runs/a --fit backlash --budget 120 --window=2 --out c") == \
        "snake-hil calibrate runs/a --fit backlash --out c --budget 4 --windows 4 --window 0.5 --no-plots"


def test_commands_of_a_console_block_join_continuations_and_skip_output(tmp_path: Path) -> None:
    page = tmp_path / "page.md"
    page.write_text("# t\n\n```console\n$ snake-hil run a.toml \\\n    --mode lockstep\nrun folder: x\n$ ls\n```\n\n"
                    "```{code-block} toml\n:caption: my.toml\nspec = 1\n```\n\n```text\n$ not code\n```\n")
    found = blocks(page)
    assert [b.language for b in found] == ["console", "toml"]
    assert found[0].commands() == ["snake-hil run a.toml --mode lockstep", "ls"]
    assert found[1].options == {"caption": "my.toml"}
    assert found[1].text == "spec = 1\n"


def test_a_command_that_hangs_in_process_is_stopped_and_fails(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import tests.docs.test_pages as harness

    monkeypatch.setattr(harness, "GUARD_S", 1.0)
    env = {name: value for name, value in os.environ.items() if not name.startswith("SNAKE_HIL_")}
    with pytest.raises(AssertionError, match="did not end within 1 s"):  # a service run as a plain command
        in_process("snake-hil mocap serve --command-port 0 --data-port 0", tmp_path, env)
