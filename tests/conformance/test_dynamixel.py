"""``snake-hil replay``: a recorded lockstep run's instruction packets sent again, raw, through a
real transport (an in-process port or the emulator's pty), to fresh emulated chains -- the same,
one with another model at ID 3, one with a silent ID -- and the differences of their status
packets from the recording."""

from __future__ import annotations

import dataclasses
import random
import re
from collections import Counter
from pathlib import Path
from typing import Any

import pytest

from snake_hil.cli import main
from snake_hil.clock import VirtualClock
from snake_hil.conformance.dynamixel import PacketReplayReport, replay_packets, replay_run
from snake_hil.emulator.dynamixel.bus import EmulatedBus
from snake_hil.emulator.dynamixel.ports import in_process_url
from snake_hil.recording.mcap_run import read_packets
from snake_hil.recording.packets import PacketStream
from snake_hil.wire.dynamixel.control_table import MODELS
from snake_hil.wire.wiring import BusWiring, load_wiring
from tests.paths import ROOT, SCENARIOS

SIM6 = ROOT / "bus" / "sim6.toml"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 1 s lockstep run of the n = 6 robot on the emulated MX-64(2.0) chain, with its run.mcap."""
    out = tmp_path_factory.mktemp("runs")
    assert main(["hil", str(SCENARIOS / "paper_n6_case2.toml"), "--mode", "lockstep", "--duration", "1",
                 "--out", str(out), "--no-plots"]) == 0
    (folder,) = [p for p in out.iterdir() if p.is_dir()]
    return folder


@pytest.fixture(scope="module")
def packets(run_dir: Path) -> list[dict[str, Any]]:
    return read_packets(run_dir / "run.mcap")


@pytest.fixture(scope="module")
def wiring() -> BusWiring:
    return load_wiring(SIM6)


def replay_on(bus: EmulatedBus, packets: list[dict[str, Any]], wiring: BusWiring) -> PacketReplayReport:
    """Replay through an in-process port on the bus's chain (its own virtual clock)."""
    return replay_run(packets, in_process_url(bus.chain, VirtualClock(), bus.wiring.baud), wiring)


def answers(packets: list[dict[str, Any]]) -> int:
    return sum(p["direction"] == "rx" for p in packets)


def recorded_exchanges(packets: list[dict[str, Any]]) -> list[tuple[dict[str, Any], list[dict[str, Any]]]]:
    """(instruction, its recorded status packets), from the recording's own records."""
    out: list[tuple[dict[str, Any], list[dict[str, Any]]]] = []
    for packet in packets:
        if packet["direction"] == "tx":
            out.append((packet, []))
        else:
            out[-1][1].append(packet)
    return out


# --- (a) an unmodified replay --------------------------------------------------------------------

def test_replay_on_a_fresh_emulated_chain_is_conformant(packets: list[dict[str, Any]], wiring: BusWiring) -> None:
    report = replay_run(packets, f"emulated:{SIM6}", wiring)
    assert report.conformant, "\n".join(report.lines())
    assert report.requests == sum(p["direction"] == "tx" for p in packets)
    assert report.answers_compared == report.recorded_answers == report.received_answers == answers(packets) > 0
    assert report.not_compared == ["Present Position"]  # the physics: ideal servos, not the recorded plant
    assert report.lines()[-1] == "conformant: every status packet matches the recording"


def test_replay_through_the_cli_on_the_emulators_pty(run_dir: Path, packets: list[dict[str, Any]],
                                                     wiring: BusWiring, capsys: pytest.CaptureFixture[str]) -> None:
    with EmulatedBus(wiring) as bus:  # served on a pty: the SDK's own serial PortHandler, on the wall clock
        pty = bus.port
        assert main(["replay", str(run_dir), "--port", pty, "--speed", "2"]) == 0
    out = capsys.readouterr().out
    assert f"replay of {run_dir / 'run.mcap'} ({len(packets)} packets) on {pty}: 1000000 bps, Protocol 2.0" in out
    assert f"{answers(packets)} recorded, {answers(packets)} received, {answers(packets)} compared" in out
    assert "conformant: every status packet matches the recording" in out


# --- (b) another model at ID 3 ---------------------------------------------------------------------

def test_a_run_records_its_model_check(packets: list[dict[str, Any]], wiring: BusWiring) -> None:
    # the chain is opened and its models checked before the run folder exists: its port's bytes
    # are kept from the opening, so the recording starts with a PING of every wired servo
    check = packets[:20]
    assert [p["kind"] for p in check] == ["PING", "STATUS"] * 10
    assert [p["id"] for p in check[::2]] == [servo.id for servo in wiring.servos]
    assert {p["t"] for p in check} == {0.0}


def test_another_model_at_id_3_differs_in_its_ping_only(packets: list[dict[str, Any]], wiring: BusWiring,
                                                        tmp_path: Path) -> None:
    # an MX-106(2.0) at ID 3: the same register layout as the MX-64(2.0) for every register the run
    # touches (Return Delay Time 9, Operating Mode 11, Torque Enable 64, Hardware Error Status 70,
    # Bus Watchdog 98, Goal Position 116, Present Position 132), so only the PING tells it apart
    swapped = tmp_path / "id3_mx106.toml"
    text, count = re.subn(r"(\[\[servo\]\]\nid = 3\nmodel = )311", r"\g<1>321", SIM6.read_text())
    assert count == 1
    swapped.write_text(text)
    for name in ("Return Delay Time", "Operating Mode", "Torque Enable", "Hardware Error Status", "Bus Watchdog",
                 "Goal Position", "Present Position"):
        assert MODELS[321].register(name) == MODELS[311].register(name), name

    report = replay_on(EmulatedBus(load_wiring(swapped)), packets, wiring)
    assert report.answers_compared == answers(packets)
    (difference,) = report.differences
    assert (difference.servo_id, difference.kind, difference.request) == (3, "value", "PING ID 3")
    assert difference.registers == ("Model Number", "Firmware Version")
    assert difference.recorded == f"Model Number 311, Firmware Version {MODELS[311].firmware}"
    assert difference.got == f"Model Number 321, Firmware Version {MODELS[321].firmware}"
    assert not report.conformant
    assert "PING ID 3: ID 3 values: recorded Model Number 311" in "\n".join(report.lines())


# --- (c) a silent ID --------------------------------------------------------------------------------

def silent_bus(wiring: BusWiring, how: str) -> EmulatedBus:
    if how == "silent flag":
        bus = EmulatedBus(wiring)
        bus.set_silent(3)
        return bus
    return EmulatedBus(dataclasses.replace(wiring, servos=tuple(s for s in wiring.servos if s.id != 3)))


@pytest.mark.parametrize("how", ["silent flag", "not wired"])
def test_a_silent_id_3_is_missing_answers(packets: list[dict[str, Any]], wiring: BusWiring, how: str) -> None:
    report = replay_on(silent_bus(wiring, how), packets, wiring)
    # ID 3's own answers, and in every SYNC_READ those of the IDs after it: each servo of a chained
    # sync read sends its status after its predecessor's, so they wait for one that never comes
    # (the emulator models the real bus so; the recording's reads all ask IDs 1-10 in order)
    expected: Counter[tuple[float, int]] = Counter()
    for request, statuses in recorded_exchanges(packets):
        if request["kind"] == "SYNC_READ":
            assert request["ids"] == list(range(1, 11))
            expected.update((request["t"], s["id"]) for s in statuses if s["id"] >= 3)
        else:
            expected.update((request["t"], s["id"]) for s in statuses if s["id"] == 3)
    assert {d.kind for d in report.differences} == {"missing"}
    assert Counter((d.t, d.servo_id) for d in report.differences) == expected
    assert report.answers_compared == answers(packets) - len(report.differences) > 0
    first = next(d for d in report.differences if d.request.startswith("SYNC_READ"))
    assert first.request == "SYNC_READ Present Position (132, 4 bytes) of IDs 1-10"
    assert first.got == "nothing"
    writes = [d for d in report.differences if d.request.startswith("WRITE")]
    assert writes
    assert all(d.request.endswith("to ID 3") for d in writes)


def test_an_answer_the_recording_has_not_is_extra(packets: list[dict[str, Any]], wiring: BusWiring) -> None:
    # as recorded on a chain where the last servo (ID 10, so no chained silence) never answered
    without_10 = [p for p in packets if not (p["direction"] == "rx" and p["id"] == 10)]
    report = replay_on(EmulatedBus(wiring), without_10, wiring)
    assert {(d.kind, d.servo_id) for d in report.differences} == {("extra", 10)}
    assert len(report.differences) == answers(packets) - answers(without_10)
    assert report.answers_compared == answers(without_10)


def test_garbage_answers_are_differences_not_a_crash(packets: list[dict[str, Any]], wiring: BusWiring) -> None:
    bus = EmulatedBus(wiring)
    noise = random.Random(7)

    def corrupt_5(servo_id: int, status: bytes) -> bytes:  # noise before ID 5's status and a bad CRC
        if servo_id != 5:
            return status
        return bytes([0x00, 0xFF, 0x42]) + status[:-1] + bytes([status[-1] ^ 0xFF])

    bus.set_reply_filter(corrupt_5)
    report = replay_on(bus, packets, wiring)
    kinds = Counter((d.kind, d.servo_id) for d in report.differences)
    fives = sum(1 for p in packets if p["direction"] == "rx" and p["id"] == 5)
    assert kinds == {("missing", 5): fives, ("unreadable", None): fives}
    assert all("CRC mismatch" in d.got for d in report.differences if d.kind == "unreadable")

    bus = EmulatedBus(wiring)
    bus.set_reply_filter(lambda servo_id, status: bytes(noise.randrange(256) for _ in range(noise.randrange(40))))
    report = replay_packets(packets[:200], _open(bus, wiring), models={})
    assert not report.conformant
    assert report.answers_compared <= report.received_answers


def _open(bus: EmulatedBus, wiring: BusWiring) -> Any:
    from snake_hil.ports import open_port

    return open_port(in_process_url(bus.chain, VirtualClock(), wiring.baud), wiring.baud)


def test_indirect_data_counts_as_the_register_it_points_at(wiring: BusWiring) -> None:
    """Indirect Data 1-4 mapped onto Present Position (not compared), 5 onto Torque Enable (compared)."""
    from dynamixel_sdk import COMM_SUCCESS, PacketHandler

    from snake_hil.ports import TapPort, open_port
    from snake_hil.wire.dynamixel.protocol import encode_status2

    spec = MODELS[311]
    stream = PacketStream(2)
    records: list[dict[str, Any]] = []
    port = TapPort(open_port(f"emulated:{SIM6}", wiring.baud),
                   lambda direction, data: records.extend(stream.feed_dicts(0.0, direction, data)))
    handler = PacketHandler(2.0)
    first = spec.address("Indirect Address 1")
    data = spec.address("Indirect Data 1")
    try:
        targets = [*range(spec.address("Present Position"), spec.address("Present Position") + 4),
                   spec.address("Torque Enable")]
        for k, target in enumerate(targets):
            assert handler.write2ByteTxRx(port, 1, first + 2 * k, target)[0] == COMM_SUCCESS
        assert handler.write1ByteTxRx(port, 1, spec.address("Torque Enable"), 1)[0] == COMM_SUCCESS
        assert handler.readTxRx(port, 1, data, 5)[1] == COMM_SUCCESS
    finally:
        port.closePort()
    status = records[-1]
    assert status["direction"] == "rx"
    assert bytes.fromhex(status["params"])[4] == 1  # Torque Enable through Indirect Data 5

    def recorded_with(params: bytes) -> list[dict[str, Any]]:  # as if the recorded servo had said so
        return [*records[:-1], {**status, "bytes": encode_status2(1, 0, params).hex(" "), "params": params.hex(" ")}]

    moved = recorded_with((1234).to_bytes(4, "little") + b"\x01")  # another position: the physics
    report = replay_on(EmulatedBus(wiring), moved, wiring)
    assert report.conformant, "\n".join(report.lines())
    assert report.not_compared == [f"Indirect Data {k} (-> Present Position)" for k in range(1, 5)]

    torque_off = recorded_with((1234).to_bytes(4, "little") + b"\x00")
    (difference,) = replay_on(EmulatedBus(wiring), torque_off, wiring).differences
    assert difference.request == f"READ Indirect Data 1 .. Indirect Data 5 ({data}, 5 bytes) of ID 1"
    assert difference.registers == ("Indirect Data 5 (-> Torque Enable)",)
    assert (difference.recorded, difference.got) == ("Indirect Data 5 (-> Torque Enable) 0",
                                                     "Indirect Data 5 (-> Torque Enable) 1")


# --- (d) bad input, through the command line --------------------------------------------------------

def error_of(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    assert main(["replay", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("snake-hil: error: "), err
    assert "\n" not in err, err
    return err


@pytest.mark.slow
def test_bad_input_is_one_line_exit_2(run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    port = f"emulated:{SIM6}"
    empty = tmp_path / "empty_run"
    empty.mkdir()
    assert f"{empty}: no run.mcap" in error_of(capsys, str(empty), "--port", port)
    missing = tmp_path / "nothing.mcap"
    assert f"{missing}: no such run folder or MCAP file" in error_of(capsys, str(missing), "--port", port)
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"\x89MCAP0\r\n" + bytes(range(256)) * 4)
    assert f"{garbage}: not a readable MCAP recording" in error_of(capsys, str(garbage), "--port", port)
    for speed in ("0", "-2", "nan", "inf"):
        assert f"--speed {float(speed)}: must be a finite number > 0" in error_of(
            capsys, str(run_dir), "--port", port, "--speed", speed)
    canopen_bus = ROOT / "bus" / "sim6_canopen.toml"
    assert "a CANopen wiring file; replay needs a Dynamixel one" in error_of(
        capsys, str(run_dir), "--port", port, "--bus", str(canopen_bus))
    p1 = ROOT / "bus" / "mixed_models_p1.toml"
    assert f"{p1}: Protocol 1.0, but {run_dir / 'run.mcap'} recorded Protocol 2.0 packets" in error_of(
        capsys, str(run_dir), "--port", port, "--bus", str(p1))
    assert "cannot open port /nonexistent/ttyUSB9" in error_of(capsys, str(run_dir), "--port", "/nonexistent/ttyUSB9")

    # a CANopen run: its frames are in bus.asc, its run.mcap has no Dynamixel packet
    out = tmp_path / "canopen"
    assert main(["hil", str(SCENARIOS / "paper_n6_case2.toml"), "--mode", "lockstep", "--bus", str(canopen_bus),
                 "--duration", "0.1", "--out", str(out), "--no-plots"]) == 0
    (can_run,) = list(out.iterdir())
    capsys.readouterr()
    assert f"{can_run / 'run.mcap'}: no Dynamixel packets recorded" in error_of(capsys, str(can_run), "--port", port)


@pytest.mark.slow
def test_not_conformant_exits_1(run_dir: Path, wiring: BusWiring, capsys: pytest.CaptureFixture[str]) -> None:
    bus = EmulatedBus(wiring)
    bus.set_silent(10)
    with bus:
        assert main(["replay", str(run_dir / "run.mcap"), "--port", bus.port, "--bus", str(SIM6),
                     "--speed", "4"]) == 1
    out = capsys.readouterr().out
    (verdict,) = [line for line in out.splitlines() if line.lstrip().startswith("NOT conformant:")]
    # every answer of ID 10 is missing; on a loaded machine another servo's answer may come late too
    per_id = {int(i): int(count) for i, count in re.findall(r"ID (\d+): (\d+)", verdict)}
    assert per_id[10] >= 10, verdict
    assert all(count < per_id[10] for i, count in per_id.items() if i != 10), verdict
    assert re.search(r"SYNC_READ Present Position \(132, 4 bytes\) of IDs 1-10: (ID 10 missing answer|IDs [\d, -]*10 "
                     r"missing answers)", out)
