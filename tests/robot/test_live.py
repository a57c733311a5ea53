"""Live head-path sources: JSON lines over a real UDP socket, scripted keys, and what the feed reports."""

from __future__ import annotations

import json
import math
import socket

import numpy as np
import pytest

from snake_hil.reference.online import GrowingPath, LiveLimits, LivePath
from snake_hil.reference.paths import SerpenoidParams, serpenoid_path, serpenoid_range
from snake_hil.robot.live import (
    KEY_IS_DOWN,
    KEY_LEFT,
    KEY_WAS_TRIGGERED,
    KeyboardSteering,
    LiveFeed,
    ScriptedKeys,
    UdpTargetSource,
    parse_targets,
)


@pytest.fixture
def udp_source():
    source = UdpTargetSource("127.0.0.1", 0)
    yield source
    source.close()


def send(address, *datagrams: bytes) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for datagram in datagrams:
            sock.sendto(datagram, address)


def live_path(limits: LiveLimits | None = None) -> LivePath:
    start = serpenoid_path(SerpenoidParams(), serpenoid_range(6, 0.176, 0.0)[0], 5e-4)
    return LivePath(GrowingPath.from_path(start, s_to=0.0), limits)


def test_parse_targets_takes_json_lines_and_names_every_bad_line() -> None:
    datagram = b'{"t": 1.5, "x": 0.1, "y": -0.2}\n{"x": 0.2, "y": 0}\n\n[1, 2]\n{"x": 1}\n{"x": "a", "y": 0}\nnope'
    targets, problems = parse_targets(datagram)
    assert [(t.t, t.x, t.y) for t in targets] == [(1.5, 0.1, -0.2), (None, 0.2, 0.0)]
    assert len(problems) == 4
    assert "line 4 is not a JSON object" in problems[0]
    assert "line 5 has no y" in problems[1]
    assert "line 6: x must be numbers" in problems[2]
    assert "line 7 is not JSON" in problems[3]
    assert parse_targets(b"\xff\xfe")[1][0].startswith("not UTF-8")


def test_udp_source_reads_what_arrives_on_its_socket(udp_source) -> None:
    assert udp_source.address[0] == "127.0.0.1"  # loopback unless told otherwise
    send(udp_source.address, b'{"t": 1, "x": 0.01, "y": 0}\n{"t": 2, "x": 0.02, "y": 0}', b'{"x": 0.03, "y": 0}')
    targets: list = []
    for _ in range(50):  # loopback delivery is immediate, but not synchronous
        targets += udp_source.read(0.0)[0]
        if len(targets) == 3:
            break
    assert [t.x for t in targets] == [0.01, 0.02, 0.03]
    assert udp_source.read(0.0) == ([], [])  # nothing more: no blocking


def test_a_busy_port_is_refused_with_the_address() -> None:
    first = UdpTargetSource("127.0.0.1", 0)
    try:
        with pytest.raises(OSError, match=f"udp 127.0.0.1:{first.address[1]}"):
            UdpTargetSource("127.0.0.1", first.address[1])
    finally:
        first.close()


def test_scripted_keys_read_like_pybullets_keyboard() -> None:
    keys = ScriptedKeys([(1.0, "left", "down"), (2.0, "left", "up")])
    assert keys(0.5) == {}
    assert keys(1.0) == {KEY_LEFT: KEY_IS_DOWN | KEY_WAS_TRIGGERED}
    assert keys(1.5) == {KEY_LEFT: KEY_IS_DOWN}
    assert keys(2.0) == {}
    with pytest.raises(ValueError, match="scripted key"):
        ScriptedKeys([(0.0, "enter", "down")])


def test_keyboard_steering_turns_while_left_is_held_and_stops_on_space() -> None:
    keys = ScriptedKeys([(1.0, "left", "down"), (2.0, "left", "up"), (3.0, "space", "down"), (3.02, "space", "up")])
    steer = KeyboardSteering(keys, 0.0, 0.0, 0.0, speed=0.01, turn_curvature=50.0, max_speed=0.1)
    points = [steer.read(0.02 * k)[0][0] for k in range(0, 250)]
    assert steer.heading == pytest.approx(0.5, abs=0.011)  # held for 1 s: 50 1/m x 0.01 m/s = 0.5 rad/s
    assert points[40].y == pytest.approx(0.0)
    assert points[40].x == pytest.approx(0.008)
    assert points[140].y > 0.001  # it turned left
    assert (points[-1].x, points[-1].y) == (points[160].x, points[160].y)  # stopped at t = 3 s
    assert all(p.t is None for p in points)  # unstamped: the head is there live_delay later


def test_feed_reports_rejected_ticks_and_silence_once_the_head_waits(udp_source) -> None:
    live = live_path(LiveLimits(spacing=0.01, max_speed=0.1, delay=1.0))
    feed = LiveFeed(live, udp_source, timeout=0.5)
    end = live.path.points[-1]
    heading = live.start_heading
    ahead = [end + d * np.array([math.cos(heading), math.sin(heading)]) for d in (0.02, 0.04)]
    lines = "\n".join(json.dumps({"t": t, "x": p[0], "y": p[1]}) for t, p in zip((1.0, 2.0), ahead, strict=True))

    def poll(t: float, *datagrams: bytes) -> dict:
        """Send, then poll until what was sent has been read (loopback delivery is not synchronous)."""
        before = live.accepted + live.rejected
        send(udp_source.address, *datagrams)
        report = feed.poll(t)
        for _ in range(200):
            if not datagrams or live.accepted + live.rejected > before:
                break
            report = feed.poll(t)
        assert report is not None
        return {fault: present for fault, present, _ in report.observations} | {"report": report}

    state = poll(0.0, lines.encode())
    assert state == {"live_path_rejected": False, "live_path_silent": False, "report": state["report"]}
    assert live.accepted == 2
    state = poll(0.1, b"garbage")
    assert state["live_path_rejected"]
    assert state["report"].rejections[0].reason == "garbage"
    assert not poll(0.2)["live_path_rejected"]  # a clean tick: recovered
    assert not poll(2.0)["live_path_silent"]  # the head reached the last target only now
    assert not poll(2.4)["live_path_silent"]
    assert poll(2.6)["live_path_silent"]  # waiting for 0.6 s with nothing valid arriving: silent
    assert feed.summary()["live_targets_rejected"] == {"garbage": 1}


def test_parse_targets_survives_what_json_and_float_cannot_take() -> None:
    huge = b'{"x": 1' + b"0" * 400 + b', "y": 0}'  # an integer no float holds
    many_digits = b'{"x": ' + b"9" * 5000 + b', "y": 0}'  # beyond Python's int-from-text limit
    deep = b"[" * 60_000  # deeper than the JSON decoder recurses
    for datagram in (huge, many_digits, deep):
        targets, problems = parse_targets(datagram)
        assert targets == []
        assert len(problems) == 1
    assert "too large" in parse_targets(huge)[1][0] or "longer than" in parse_targets(huge)[1][0]
    assert "longer than 1000 characters" in parse_targets(deep)[1][0]


def test_the_keyboards_own_targets_are_never_refused_even_at_full_speed() -> None:
    presses = [(0.1 * k, "up", "down") for k in range(1, 40)] + [(0.1 * k + 0.05, "up", "up") for k in range(1, 40)]
    live = live_path(LiveLimits(spacing=0.01, max_speed=0.1, delay=1.0))
    steer = KeyboardSteering(ScriptedKeys(presses), 0.0, 0.0, 1.0, speed=0.01, turn_curvature=4.0, max_speed=0.1)
    end = live.path.points[-1]
    steer.x, steer.y = float(end[0]), float(end[1])
    steer.heading = live.start_heading
    refused = []
    for k in range(500):
        for target in steer.read(0.02 * k)[0]:
            refused.append(live.add(0.02 * k, target.t, target.x, target.y))
    assert steer.speed == pytest.approx(0.09)  # capped at 0.9 live_max_speed
    assert [r for r in refused if r is not None] == []


def test_targets_from_a_sender_not_allowed_are_refused_counted_and_reported_once(udp_source) -> None:
    """Issue 31 item 2: 127.0.0.2 was accepted. By default only the loopback address the source
    listens on may steer; another sender's datagrams are not read, and are no bad input either."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
        stranger.bind(("127.0.0.2", 0))
        for _ in range(3):
            stranger.sendto(b'{"x": 0.5, "y": 0.5}', udp_source.address)
        send(udp_source.address, b'{"x": 0.01, "y": 0}')  # from 127.0.0.1: taken
        targets: list = []
        problems: list = []
        for _ in range(200):  # loopback delivery is immediate, but not synchronous
            got, bad = udp_source.read(0.0)
            targets += got
            problems += bad
            if targets and udp_source.refused_datagrams == 3:
                break
    assert [t.x for t in targets] == [0.01]
    assert problems == []  # refused, not garbage: nothing for the safety policy to hold on
    assert udp_source.refused_senders == {"127.0.0.2": 3}
    assert udp_source.new_refused_senders() == ["127.0.0.2"]
    assert udp_source.new_refused_senders() == []  # reported once


def test_an_allow_list_takes_its_senders_only() -> None:
    source = UdpTargetSource("127.0.0.1", 0, allow=["127.0.0.2"])
    try:
        assert source.allowed == ["127.0.0.2/32"]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as friend:
            friend.bind(("127.0.0.2", 0))
            friend.sendto(b'{"x": 0.02, "y": 0}', source.address)
            send(source.address, b'{"x": 0.03, "y": 0}')  # 127.0.0.1 is not on the list
            targets: list = []
            for _ in range(200):
                targets += source.read(0.0)[0]
                if targets and source.refused_datagrams:
                    break
        assert [t.x for t in targets] == [0.02]
        assert source.refused_senders == {"127.0.0.1": 1}
    finally:
        source.close()


@pytest.mark.parametrize(("reference", "problem"), [
    ({"live_listen": "0.0.0.0:1520"}, "live_listen = '0.0.0.0:1520': listens beyond loopback"),
    ({"live_listen": "0.0.0.0:1520", "live_listen_beyond_loopback": True}, "live_allow = None: must name the senders"),
    ({"live_listen": "127.0.0.1:1520", "live_listen_beyond_loopback": True}, "is a loopback address"),
    ({"live_allow": []}, "names no sender"),
    ({"live_allow": ["10.0.0.300"]}, "live_allow[0] = '10.0.0.300': must be an IP address or network"),
    ({"live_listen": "localhost:1520"}, "the host must be an IPv4 address"),
])
def test_listening_beyond_loopback_must_be_named_with_its_senders(reference: dict, problem: str) -> None:
    """Issue 31 item 2: live_listen = "0.0.0.0:1520" passed check and run: anyone on the LAN could
    steer. Now it takes an explicit key and an allow-list, refused at load otherwise."""
    from snake_hil.scenario import ScenarioError, scenario_from_dict

    data = {"spec": 1, "name": "live", "robot": {"n": 6}, "reference": {"path": "live", **reference}}
    with pytest.raises(ScenarioError) as refused:
        scenario_from_dict(data, "live.toml")
    assert problem in str(refused.value)
    named = {"path": "live", "live_listen": "0.0.0.0:0", "live_listen_beyond_loopback": True,
             "live_allow": ["192.168.1.0/24"]}
    scenario = scenario_from_dict({**data, "reference": named}, "live.toml")
    assert scenario.reference.live_allow == ("192.168.1.0/24",)
