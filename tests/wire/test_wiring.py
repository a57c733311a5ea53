"""Wiring files: the shipped ones load; bad ones are rejected naming file, key and value."""

from pathlib import Path

import pytest

from snake_hil.wire.wiring import WiringError, load_wiring
from tests.paths import ROOT


@pytest.mark.parametrize(("name", "count"), [("sim6", 10), ("sim8", 14), ("mx64r_n6", 10)])
def test_shipped_wiring_files(name: str, count: int) -> None:
    wiring = load_wiring(ROOT / "bus" / f"{name}.toml")
    assert len(wiring.servos) == count
    assert wiring.protocol == 2
    assert wiring.baud == 1_000_000
    assert wiring.by_joint("yaw1").id == 1


@pytest.mark.parametrize(
    ("body", "expected"),
    [
        ('baud = 1000000\nprotocol = 2\nport = "x"\nspeed = 3\n', "unknown key 'speed' (= 3)"),
        ('baud = 123\nprotocol = 2\nport = "x"\n', "baud = 123: must be one of"),
        ('baud = 1000000\nprotocol = 3\nport = "x"\n', "protocol = 3: must be 1 or 2"),
        ('baud = 1000000\nprotocol = 2\nport = "x"\n[[servo]]\nid = 1\nmodel = 999\njoint = "yaw1"\n',
         "[[servo]] #1 model = 999"),
        ('baud = 1000000\nprotocol = 2\nport = "x"\n[[servo]]\nid = 1\nmodel = 310\njoint = "yaw1"\n',
         "speaks Protocol 1"),
        ('baud = 1000000\nprotocol = 2\nport = "x"\n[[servo]]\nid = 1\nmodel = 311\njoint = "elbow"\n',
         "joint = 'elbow'"),
        ('baud = 1000000\nprotocol = 2\nport = "x"\n[[servo]]\nid = 1\nmodel = 311\njoint = "yaw1"\n'
         '[[servo]]\nid = 1\nmodel = 311\njoint = "yaw2"\n', "every id must be unique"),
        ('baud = 1000000\nprotocol = 2\nport = "x"\n[[servo]]\nid = 1\nmodel = 311\njoint = "yaw1"\ndirection = 0\n',
         "direction = 0"),
    ],
)
def test_bad_wiring_is_rejected(tmp_path: Path, body: str, expected: str) -> None:
    path = tmp_path / "bus.toml"
    servo = '[[servo]]\nid = 1\nmodel = 311\njoint = "yaw1"\n'
    path.write_text("spec = 1\n" + body + ("" if "[[servo]]" in body else servo))
    with pytest.raises(WiringError) as info:
        load_wiring(path)
    assert str(info.value).startswith(str(path))
    assert expected in str(info.value)


def test_non_utf8_wiring_is_rejected(tmp_path: Path) -> None:
    path = tmp_path / "bus.toml"
    path.write_bytes(b'spec = 1\nport = "/dev/tty\xff"\nbaud = 1000000\nprotocol = 2\n')
    with pytest.raises(WiringError) as info:
        load_wiring(path)
    assert str(info.value).startswith(f"{path}: not UTF-8 text (")
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("body", "expected"),
    [
        ('baud = 1000000\nprotocol = 2\nport = "x"\nservo = [5]\n', "[[servo]] #1 must be a table, got 5"),
        ('baud = 1000000\nprotocol = 2\nport = "x"\nservo = 5\n', "servo = 5: must be an array of tables"),
        ('baud = 1000000\nprotocol = 2\nport = "x"\nservo = [{id = 1, model = 311, joint = "yaw1"}, "x"]\n',
         "[[servo]] #2 must be a table, got 'x'"),
        ('baud = 1000000\nprotocol = 2.0\nport = "x"\n', "protocol = 2.0: must be an integer"),
        ('baud = 1000000\nprotocol = 2\nport = 5\n', "port = 5: must be a string"),
    ],
)
def test_wiring_values_of_the_wrong_kind(tmp_path: Path, body: str, expected: str) -> None:
    path = tmp_path / "bus.toml"
    path.write_text("spec = 1\n" + body)
    with pytest.raises(WiringError) as info:
        load_wiring(path)
    assert str(info.value).startswith(str(path))
    assert expected in str(info.value)


@pytest.mark.parametrize("spec", ["1.0", "true", '"1"'])
def test_wiring_spec_must_be_the_integer_1(tmp_path: Path, spec: str) -> None:
    path = tmp_path / "bus.toml"
    path.write_text(f'spec = {spec}\nbaud = 1000000\nprotocol = 2\nport = "x"\n[[servo]]\nid = 1\nmodel = 311\n'
                    'joint = "yaw1"\n')
    with pytest.raises(WiringError, match="spec = "):
        load_wiring(path)


def test_the_shipped_sim_wirings_are_the_default_chains() -> None:
    """Runs without --bus use default_wiring(n); it must be what bus/sim{n}.toml says."""
    from snake_hil.wire.wiring import default_wiring, load_wiring
    from tests.paths import ROOT

    for n in (6, 8, 10, 12, 16):
        shipped = load_wiring(ROOT / "bus" / f"sim{n}.toml")
        default = default_wiring(n)
        assert (shipped.baud, shipped.protocol, shipped.servos) == (default.baud, default.protocol, default.servos)
