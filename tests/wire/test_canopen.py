"""CANopen vocabulary: the CiA 402 state machine as data, the drive's EDS, and CANopen wiring files."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from snake_hil.wire.canopen import cia402
from snake_hil.wire.canopen.cia402 import State
from snake_hil.wire.canopen.dictionary import EdsError, load_eds
from snake_hil.wire.wiring import WiringError, load_any_wiring, load_wiring
from tests.paths import ROOT


def test_the_402_transitions_of_the_standard() -> None:
    go = cia402.transition
    assert go(State.SWITCH_ON_DISABLED, 0x06, 0) == State.READY_TO_SWITCH_ON  # 2
    assert go(State.READY_TO_SWITCH_ON, 0x07, 0x06) == State.SWITCHED_ON  # 3
    assert go(State.READY_TO_SWITCH_ON, 0x0F, 0x06) == State.OPERATION_ENABLED  # 3 + 4
    assert go(State.SWITCHED_ON, 0x0F, 0x07) == State.OPERATION_ENABLED  # 4
    assert go(State.OPERATION_ENABLED, 0x07, 0x0F) == State.SWITCHED_ON  # 5
    assert go(State.SWITCHED_ON, 0x06, 0x07) == State.READY_TO_SWITCH_ON  # 6
    assert go(State.READY_TO_SWITCH_ON, 0x02, 0x06) == State.SWITCH_ON_DISABLED  # 7
    assert go(State.OPERATION_ENABLED, 0x06, 0x0F) == State.READY_TO_SWITCH_ON  # 8
    assert go(State.OPERATION_ENABLED, 0x00, 0x0F) == State.SWITCH_ON_DISABLED  # 9
    assert go(State.OPERATION_ENABLED, 0x02, 0x0F) == State.QUICK_STOP_ACTIVE  # 11
    assert go(State.QUICK_STOP_ACTIVE, 0x0F, 0x02, quick_stop_to_disabled=False) == State.OPERATION_ENABLED  # 16
    assert go(State.QUICK_STOP_ACTIVE, 0x0F, 0x02) == State.QUICK_STOP_ACTIVE
    assert go(State.FAULT, 0x80, 0x00) == State.SWITCH_ON_DISABLED  # 15, on the rising edge only
    assert go(State.FAULT, 0x80, 0x80) == State.FAULT
    assert go(State.FAULT, 0x0F, 0x00) == State.FAULT
    for state, bits in cia402.STATUSWORD.items():
        assert cia402.state_of(bits | cia402.VOLTAGE_ENABLED | cia402.REMOTE) == state


def test_the_drive_eds_declares_the_objects_of_the_issue() -> None:
    od = load_eds(5)
    for index in (0x1000, 0x1017, 0x1400, 0x1600, 0x1800, 0x1A00, 0x6040, 0x6041, 0x6060, 0x6061, 0x6064,
                  0x606C, 0x607A, 0x60FF, 0x6077, 0x607D):
        assert od.has_object(index), hex(index)
    assert od.entry(0x1400, 1).default == 0x205  # $NODEID + 0x200
    assert od.entry(0x6041, 0).pdo_mappable
    assert not od.entry(0x6041, 0).writable
    assert od.entry(0x607D, 1).default == -(2**31)


def test_a_bad_eds_is_refused_naming_the_section(tmp_path: Path) -> None:
    eds = tmp_path / "bad.eds"
    eds.write_text("[1000]\nParameterName=x\nObjectType=0x7\nDataType=0x0042\nAccessType=ro\n")
    with pytest.raises(EdsError, match=r"bad.eds \[1000\]: DataType 0x000F \(DOMAIN: what canopen makes of a type"):
        load_eds(1, eds)
    eds.write_text("[1000]\nParameterName=x\nObjectType=0x7\nDataType=0x0005\nAccessType=ro\nDefaultValue=300\n")
    with pytest.raises(EdsError, match="DefaultValue 300 does not fit UNSIGNED8"):
        load_eds(1, eds)


def test_canopen_wiring_files_load_and_bad_ones_name_the_key(tmp_path: Path) -> None:
    for n in (6, 8):
        wiring = load_any_wiring(ROOT / "bus" / f"sim{n}_canopen.toml")
        assert wiring.protocol == "canopen"
        assert len(wiring.servos) == 2 * (n - 1)
        assert wiring.by_joint(f"pitch{n}").id == 2 * (n - 1)
    assert load_any_wiring(ROOT / "bus" / "canopen_template.toml").interface == "socketcan"
    with pytest.raises(WiringError, match="this needs a Dynamixel chain"):
        load_wiring(ROOT / "bus" / "sim6_canopen.toml")
    base = (ROOT / "bus" / "sim6_canopen.toml").read_text()
    cases = {
        "bitrate = 1000000": ("bitrate = 333", "bitrate = 333: must be one of"),
        'interface = "virtual"': ('interface = ""', "interface = '': must be a non-empty string"),
        "node = 3\n": ("node = 127\n", r"drive\[2\].node = 127: must be a node ID 1..127, not the controller's"),
        'joint = "yaw2"': ('joint = "yaw1"', "drive.joint = 'yaw1': appears twice"),
        "direction = 1\nzero = 0\n\n[[drive]]\nnode = 4": ("direction = 2\nzero = 0\n\n[[drive]]\nnode = 4",
                                                          r"drive\[2\].direction = 2: must be 1 or -1"),
        "controller_node = 127": ("controller_node = 127\nbaud = 1", "baud = 1: unknown key"),
    }
    for old, (new, message) in cases.items():
        assert old in base, old
        path = tmp_path / "w.toml"
        path.write_text(base.replace(old, new, 1))
        with pytest.raises(WiringError, match=message):
            load_any_wiring(path)


@pytest.mark.parametrize(("key", "value", "problem"), [
    ("gear_ratio", "inf", "must be a finite number > 0"),
    ("counts_per_rev", "100000000000000000000", "counts per joint turn, must be 1,000..536,870,912"),
    ("counts_per_rev", "1", "counts per joint turn, must be 1,000..536,870,912"),
])
def test_an_encoder_that_cannot_be_carried_in_32_bits_or_resolves_nothing_is_refused(
        tmp_path: Path, key: str, value: str, problem: str) -> None:
    """Issue 30 item 9: gear_ratio = inf, counts_per_rev = 1e20 or 1 were accepted."""
    text = (ROOT / "bus" / "sim6_canopen.toml").read_text(encoding="utf-8")
    default = {"gear_ratio": "gear_ratio = 1.0", "counts_per_rev": "counts_per_rev = 4096"}[key]
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(default, f"{key} = {value}", 1), encoding="utf-8")
    with pytest.raises(WiringError, match=rf"drive\[0\]\.{key}.*{re.escape(problem)}"):
        load_any_wiring(path)


def test_a_joint_the_robot_does_not_have_is_named(tmp_path: Path) -> None:
    """Issue 30 item 9: yaw9 on an n = 6 robot was reported as the missing yaw1."""
    from snake_hil.robot.chain import ChainError, check_wiring_covers

    text = (ROOT / "bus" / "sim6_canopen.toml").read_text(encoding="utf-8").replace('"yaw1"', '"yaw9"', 1)
    path = tmp_path / "yaw9.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ChainError, match=r"drives 'yaw9', not a joint of the n = 6 robot"):
        check_wiring_covers(6, load_any_wiring(path))
