"""The command line as a user runs it: exit codes, messages, files."""

import json
from pathlib import Path

import pytest

from snake_hil.cli import main
from tests.paths import SCENARIOS


@pytest.mark.slow
def test_run_writes_folder_and_figures(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["run", str(SCENARIOS / "paper_n8_case2.toml"), "--mode", "kinematic", "--duration", "4",
                 "--out", str(tmp_path)])
    assert code == 0
    printed = capsys.readouterr().out
    (folder,) = list(tmp_path.iterdir())
    assert f"run folder: {folder}" in printed
    assert "max f_i [m]" in printed
    for name in ("paths.png", "f.png", "joint_angles.png", "w_sigma.png", "error.png", "d_k.png"):
        png = folder / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert png.stat().st_size > 10_000, name
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["mode_count"] == 67
    assert summary["duration_s"] == pytest.approx(4.0)


@pytest.mark.slow
def test_plot_redraws_a_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", str(SCENARIOS / "paper_n6_case1.toml"), "--duration", "2", "--no-plots",
                 "--out", str(tmp_path)]) == 0
    (folder,) = list(tmp_path.iterdir())
    assert not (folder / "f.png").exists()
    capsys.readouterr()
    assert main(["plot", str(folder)]) == 0
    assert (folder / "f.png").exists()
    assert str(folder / "d_k.png") in capsys.readouterr().out


def test_bad_scenario_exits_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("spec = 1\n[robot]\nn = 6\n[controller]\nswitch_perod = 2.0\n")
    assert main(["run", str(bad), "--out", str(tmp_path / "runs")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("snake-hil: error: ")
    assert "unknown key 'switch_perod'" in err
    assert "\n" not in err
    assert not (tmp_path / "runs").exists()  # nothing started


def test_modes_and_check(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["modes", "8", "--lift-limit"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0] == "n = 8: 67 modes (lift limit)"
    papers = sorted(SCENARIOS.glob("paper_*.toml"))
    assert len(papers) >= 5  # n = 6, 8 (Case 1, 2) and n = 12 Case 2
    assert main(["check", *[str(p) for p in papers]]) == 0
    assert capsys.readouterr().out.count(": ok (") == len(papers)
    assert main(["modes", "3"]) == 2


def test_direct_mode_runs_on_the_plant(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["run", str(SCENARIOS / "paper_n6_case2.toml"), "--mode", "direct", "--duration", "3",
                 "--no-plots", "--out", str(tmp_path)])
    assert code == 0
    captured = capsys.readouterr()
    assert "ground truth: sideslip of grounded wheels" in captured.out
    assert "pybullet build time" not in captured.out + captured.err
    (folder,) = list(tmp_path.iterdir())
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["mode"] == "direct"
    assert summary["physics_time_step_s"] == pytest.approx(0.005)
    assert summary["ticks"] == 150
    assert summary["ticks_with_body_on_floor"] == 0


def test_urdf_command_matches_committed_file(tmp_path: Path) -> None:
    out = tmp_path / "snake6.urdf"
    assert main(["urdf", "6", "--out", str(out)]) == 0
    assert out.read_text() == (SCENARIOS.parent / "urdf" / "snake6.urdf").read_text()
    assert main(["urdf", "1"]) == 2


@pytest.mark.slow
def test_bus_serve_and_scan_as_processes(tmp_path: Path) -> None:
    import subprocess
    import sys
    import time

    link = tmp_path / "dxl"
    serve = subprocess.Popen(
        [sys.executable, "-m", "snake_hil.cli", "bus", "serve", "--bus", str(SCENARIOS.parent / "bus" / "sim6.toml"),
         "--link", str(link)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 10
        while not link.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert link.exists(), serve.stderr.read() if serve.poll() is not None else "no pty link"
        scan = subprocess.run([sys.executable, "-m", "snake_hil.cli", "scan", "--port", str(link)],
                              capture_output=True, text=True, timeout=30)
        assert scan.returncode == 0, scan.stderr
        assert "10 servo(s)" in scan.stdout
        assert scan.stdout.count("MX-64(2.0)") == 10
    finally:
        serve.terminate()
        out, _ = serve.communicate(timeout=10)
    assert "stopped after" in out
    assert not link.exists()  # the symlink is removed on exit


def test_scan_of_a_missing_port_is_one_clear_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scan", "--port", "/dev/does-not-exist"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("snake-hil: error: cannot open port /dev/does-not-exist: No such file or directory")


@pytest.mark.slow  # >= 1.5 s: not in the fast tier
def test_a_reader_that_stops_early_ends_the_listing_quietly() -> None:
    """`snake-hil modes 16 | head -1`: the closed pipe stops the command without a traceback."""
    import subprocess
    import sys

    listing = subprocess.Popen([sys.executable, "-m", "snake_hil.cli", "modes", "16"], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE)
    assert listing.stdout is not None
    first = listing.stdout.readline()  # then the reader goes away, as head does
    listing.stdout.close()
    _, err = listing.communicate(timeout=60)
    assert first.startswith(b"n = 16: 32647 modes")
    assert listing.returncode == 0
    assert b"Traceback" not in err
    assert b"BrokenPipe" not in err


def test_a_run_shows_a_progress_bar_in_a_terminal_and_plain_lines_elsewhere(
        capsys: pytest.CaptureFixture[str]) -> None:
    import types

    from snake_hil.cli.common import Progress

    out = types.SimpleNamespace(sigma=15, f=[0.0123, 0.002])
    bar = Progress(10.0, tty=True)
    for t in (0.0, 4.0):
        bar._last = 0.0  # as if a quarter second had passed
        bar(t, out)
    bar.done()
    err = capsys.readouterr().err
    assert "run  40%|" in err
    assert "4.0/10 s [" in err
    assert "sigma  15  max f 0.0123 m]" in err
    lines = Progress(10.0, tty=False)
    lines(2.0, out)
    err = capsys.readouterr().err
    assert err == "  t =    2.0 / 10 s   sigma =  15   max f = 0.0123 m\n"  # a log keeps whole lines


@pytest.mark.slow  # >= 1.5 s: not in the fast tier
def test_a_run_folder_that_fills_up_is_one_line_exit_1_and_the_report(tmp_path: Path) -> None:
    """Issue 31 item 6: a full disk under --out ended in tracebacks from RunFolder.close, exit 1, no
    report. Here the run's process may write no file past 40 kB (RLIMIT_FSIZE: its writes then fail
    as on a full disk, EFBIG): log.csv fills at about 2 s. The run stops through the safe stop in
    one line, prints its report, exits 1, and its folder keeps what fit."""
    import resource
    import signal
    import subprocess
    import sys

    limit = 40_000

    def small_files() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write fails instead of killing the process
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    out = tmp_path / "runs"
    done = subprocess.run([sys.executable, "-m", "snake_hil.cli", "run", str(SCENARIOS / "paper_n6_case2.toml"),
                           "--mode", "kinematic", "--duration", "20", "--out", str(out)],
                          capture_output=True, text=True, preexec_fn=small_files, timeout=300)
    assert done.returncode == 1, done.stderr
    assert "Traceback" not in done.stderr, done.stderr
    assert "run stopped at t=" in done.stderr
    assert "the run folder cannot be written (File too large)" in done.stderr
    assert "is incomplete: File too large (it keeps what fit)" in done.stderr
    (run_dir,) = out.iterdir()
    assert f"run folder: {run_dir}" in done.stdout
    assert "stopped early (error: OSError: [Errno 27] File too large)" in done.stdout
    assert (run_dir / "log.csv").stat().st_size <= limit
    summary = json.loads((run_dir / "summary.json").read_text())  # small: it fits
    assert summary["stop_reason"] == "error"
    assert not list(run_dir.glob("*.tmp"))
