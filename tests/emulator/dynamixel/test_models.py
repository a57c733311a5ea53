"""Every servo model as a data file: the files load, and a chain of mixed models answers the
unmodified dynamixel-sdk with each model's number, firmware and control table."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, PacketHandler, PortHandler

from snake_hil.cli import main
from snake_hil.emulator.dynamixel.bus import EmulatedBus
from snake_hil.emulator.dynamixel.chain import TimingModel
from snake_hil.wire.dynamixel import ModelFileError
from snake_hil.wire.dynamixel.control_table import MODELS, model_from_toml
from snake_hil.wire.wiring import load_wiring
from tests.emulator.dynamixel.conftest import sdk_on
from tests.paths import ROOT

#: the model numbers of the ROBOTIS e-Manual (each page's Model Number initial value)
E_MANUAL_NUMBERS = {
    "AX-12A": 12, "MX-28(1.0)": 29, "MX-28(2.0)": 30, "MX-64(1.0)": 310, "MX-64(2.0)": 311, "MX-106(1.0)": 320,
    "MX-106(2.0)": 321, "XH430-W350": 1000, "XM430-W350": 1020, "XM430-W210": 1030, "XL430-W250": 1060,
    "XH540-W270": 1100, "XM540-W270": 1120, "XM540-W150": 1130, "XL330-M077": 1190, "XL330-M288": 1200,
}
#: addresses every model of a protocol has at the same place (the e-Manual's tables)
COMMON = {2: {"ID": 7, "Baud Rate": 8, "Operating Mode": 11, "Torque Enable": 64, "Goal Position": 116,
              "Present Position": 132, "Present Temperature": 146},
          1: {"ID": 3, "Baud Rate": 4, "Torque Enable": 24, "Goal Position": 30, "Present Position": 36,
              "Present Temperature": 43}}
MIXED = ROOT / "bus" / "mixed_models.toml"
MIXED_P1 = ROOT / "bus" / "mixed_models_p1.toml"


def test_every_model_of_the_issue_is_a_data_file_with_its_e_manual_number() -> None:
    assert {spec.name: number for number, spec in MODELS.items()} == E_MANUAL_NUMBERS
    files = sorted((ROOT / "snake_hil" / "wire" / "dynamixel" / "models").glob("*.toml"))
    assert len(files) == len(MODELS)
    for spec in MODELS.values():
        assert spec.source.startswith("https://emanual.robotis.com/docs/en/dxl/")
        for name, address in COMMON[spec.protocol].items():
            assert spec.address(name) == address, (spec.name, name)
        assert spec.register("Model Number").default == spec.model_number
        assert spec.register("Firmware Version").default == spec.firmware
        if spec.protocol == 2:  # every 2.0 model has indirect addressing
            assert spec.has("Indirect Address 1")
            assert spec.has("Indirect Data 1")
        assert spec.stall_torque > 0
        assert spec.no_load_speed > 0


def test_a_bad_model_file_is_refused_naming_the_file_and_the_register(tmp_path: Path) -> None:
    import tomllib

    data = tomllib.loads((ROOT / "snake_hil" / "wire" / "dynamixel" / "models" / "mx-64-2.toml").read_text())
    data["control_table"]["registers"][4]["size"] = 3
    with pytest.raises(ModelFileError, match=r"x.toml: \[control_table\] registers\[4\] \(Baud Rate\): size = 3"):
        model_from_toml(data, "x.toml")
    data["control_table"]["registers"][4]["size"] = 1
    data["control_table"]["registers"][5]["unit"] = "3 furlongs"
    with pytest.raises(ModelFileError, match="unit = '3 furlongs'"):
        model_from_toml(data, "x.toml")
    del data["control_table"]["registers"][5]["unit"]

    def refused(change, message: str) -> None:
        import copy

        broken = copy.deepcopy(data)
        change(broken)
        with pytest.raises(ModelFileError, match=message):
            model_from_toml(broken, "x.toml")

    registers = "control_table", "registers"
    refused(lambda d: d[registers[0]][registers[1]].append(dict(d[registers[0]][registers[1]][3], address=300)),
            "register 'ID' is declared twice")
    refused(lambda d: d[registers[0]][registers[1]][3].update(initial=300, range=[0, 300]),
            r"range = \[0, 300\]: must be min <= max within what 1 unsigned byte")
    refused(lambda d: d["model"].update(number=999), "Model Number initial = 311 but \\[model\\] says 999")
    refused(lambda d: d["model"].update(protocol=1), "Protocol 2.0 firmware's")
    refused(lambda d: d["control_table"].pop("indirect_targets"), "indirect_targets = None")
    refused(lambda d: d["control_table"]["indirect"][0].update(count=0), "first and count must be >= 1")
    refused(lambda d: d["motor"].update(torque=1.0), "unknown key 'torque'")
    refused(lambda d: d[registers[0]][registers[1]][3].update(eeprom="no"), "eeprom = 'no': must be true or false")
    refused(lambda d: d["model"].pop("operating_modes"), r"\[model\]: missing key 'operating_modes'")
    refused(lambda d: d["model"].update(operating_modes=[1, 3, 7]), "7 is not an Operating Mode this code simulates")
    refused(lambda d: d["model"].update(operating_modes=[1, 4]), "the register's initial value \\(3\\) among them")
    no_current = [r for r in data["control_table"]["registers"] if r["name"] != "Goal Current"]
    refused(lambda d: d["control_table"].update(registers=no_current), "0 needs Goal Current")


@pytest.fixture(params=[MIXED, MIXED_P1], ids=["protocol2", "protocol1"])
def mixed_chain(request: pytest.FixtureRequest) -> Iterator[tuple[PortHandler, PacketHandler, EmulatedBus]]:
    with EmulatedBus(load_wiring(request.param), timing=TimingModel(enabled=False)) as bus, sdk_on(bus) as (port, h):
        yield port, h, bus


def test_a_mixed_chain_answers_with_each_models_number_firmware_and_table(mixed_chain) -> None:
    port, h, bus = mixed_chain
    for servo in bus.wiring.servos:
        spec = MODELS[servo.model]
        model, result, error = h.ping(port, servo.id)
        assert (model, result, error) == (spec.model_number, COMM_SUCCESS, 0), spec.name
        firmware = h.read1ByteTxRx(port, servo.id, spec.address("Firmware Version"))
        assert firmware == (spec.firmware, COMM_SUCCESS, 0)
        position = spec.register("Present Position")
        read = h.read4ByteTxRx if position.size == 4 else h.read2ByteTxRx
        assert read(port, servo.id, position.address) == (servo.zero_offset, COMM_SUCCESS, 0), spec.name
        voltage = spec.register("Present Input Voltage" if spec.protocol == 2 else "Present Voltage")
        read = h.read2ByteTxRx if voltage.size == 2 else h.read1ByteTxRx
        assert read(port, servo.id, voltage.address)[0] == round(spec.rated_voltage * 10)  # [motor] rated_voltage
    if bus.wiring.protocol == 2:
        found, result = h.broadcastPing(port)
        assert result == COMM_SUCCESS
        assert found == {s.id: [s.model, MODELS[s.model].firmware] for s in bus.wiring.servos}


def test_indirect_sync_read_across_a_mixed_x_series_chain() -> None:
    wiring = load_wiring(MIXED)
    with EmulatedBus(wiring, timing=TimingModel(enabled=False)) as bus, sdk_on(bus) as (port, h):
        # Present Position (132..135) into Indirect Data 1..4 on each model; the XL330's Indirect Data
        # 1 is at 208, everyone else's at 224, so one sync read per data address
        by_data: dict[int, list[int]] = {}
        for servo in wiring.servos:
            spec = MODELS[servo.model]
            for k in range(4):
                pointer = spec.address(f"Indirect Address {k + 1}")
                assert h.write2ByteTxRx(port, servo.id, pointer, 132 + k) == (COMM_SUCCESS, 0)
            by_data.setdefault(spec.address("Indirect Data 1"), []).append(servo.id)
        assert sorted(by_data) == [208, 224]
        offsets = {s.id: s.zero_offset for s in wiring.servos}
        for data_address, ids in by_data.items():
            group = GroupSyncRead(port, h, data_address, 4)
            for servo_id in ids:
                group.addParam(servo_id)
            assert group.txRxPacket() == COMM_SUCCESS
            assert [group.getData(i, data_address, 4) for i in ids] == [offsets[i] for i in ids]



def test_scan_prints_each_models_name_and_firmware(capsys) -> None:
    with EmulatedBus(load_wiring(MIXED), timing=TimingModel(enabled=False)) as bus:
        assert main(["scan", "--port", bus.port]) == 0
    printed = capsys.readouterr().out
    assert "12 servo(s)" in printed
    for name in ("MX-28(2.0)", "XM430-W350", "XL330-M288", "XH540-W270"):
        assert name in printed


def test_the_robot_runs_on_x_series_servos(tmp_path: Path) -> None:
    """bus/xm430_n6.toml: the n = 6 robot on XM430-W350s; the chain client takes every address from
    their table, and a lockstep run behind the real SDK packet code completes."""
    from snake_hil.run_modes.lockstep import run_lockstep
    from snake_hil.scenario import load_scenario

    wiring = load_wiring(ROOT / "bus" / "xm430_n6.toml")
    assert {MODELS[s.model].name for s in wiring.servos} == {"XM430-W350"}
    scenario = load_scenario(ROOT / "scenarios" / "paper_n6_case1.toml").with_duration(4.0)
    result = run_lockstep(scenario, tmp_path, wiring)
    assert result.summary["completed"], result.summary["stop_detail"]
    assert result.summary["bus_read_failures"] == 0
    assert max(result.summary["max_f"]) < 0.02  # the paper's Case 1 in its first 4 s


def test_every_model_answers_the_instruction_set_through_the_sdk(mixed_chain) -> None:
    """Each model of the chain, at its own table's addresses: WRITE and READ (LED), REG_WRITE and
    ACTION (Goal Position), SYNC_WRITE, and on 2.0 SYNC_READ, BULK_READ, CLEAR (multi-turn), REBOOT
    and FACTORY_RESET keeping ID and baud rate (1.0's resets the ID too, so it is left to
    test_sdk_protocol1 on its MX-64)."""
    from dynamixel_sdk import GroupBulkRead, GroupSyncWrite

    port, h, bus = mixed_chain
    servos = bus.wiring.servos
    protocol = bus.wiring.protocol
    for servo in servos:
        spec = MODELS[servo.model]
        led = spec.address("LED")
        assert h.write1ByteTxRx(port, servo.id, led, 1) == (COMM_SUCCESS, 0), spec.name
        assert h.read1ByteTxRx(port, servo.id, led) == (1, COMM_SUCCESS, 0), spec.name
        goal = spec.register("Goal Position")
        target = servo.zero_offset + 100
        assert h.regWriteTxRx(port, servo.id, goal.address, goal.size, list(target.to_bytes(goal.size, "little"))) \
            == (COMM_SUCCESS, 0), spec.name
    # one broadcast ACTION, as REG_WRITE is used: the SDK never waits for the status a servo sends
    # after a unicast ACTION, which can land after its next flush and pass for the next read's reply
    assert h.action(port, 0xFE) == COMM_SUCCESS
    for servo in servos:
        goal = MODELS[servo.model].register("Goal Position")
        read = h.read4ByteTxRx if goal.size == 4 else h.read2ByteTxRx
        assert read(port, servo.id, goal.address) == (servo.zero_offset + 100, COMM_SUCCESS, 0), servo.model
    goal = MODELS[servos[0].model].register("Goal Position")  # at one address on every model of a protocol
    writer = GroupSyncWrite(port, h, goal.address, goal.size)
    for servo in servos:
        assert writer.addParam(servo.id, list((servo.zero_offset - 50).to_bytes(goal.size, "little")))
    assert writer.txPacket() == COMM_SUCCESS
    for servo in servos:
        read = h.read4ByteTxRx if goal.size == 4 else h.read2ByteTxRx
        assert read(port, servo.id, goal.address)[0] == servo.zero_offset - 50, MODELS[servo.model].name
    if protocol == 1:
        return
    reader = GroupSyncRead(port, h, goal.address, goal.size)
    bulk = GroupBulkRead(port, h)
    for servo in servos:
        spec = MODELS[servo.model]
        assert reader.addParam(servo.id)
        assert bulk.addParam(servo.id, spec.address("Present Temperature"), 1)
    assert reader.txRxPacket() == COMM_SUCCESS
    assert bulk.txRxPacket() == COMM_SUCCESS
    for servo in servos:
        spec = MODELS[servo.model]
        assert reader.getData(servo.id, goal.address, goal.size) == servo.zero_offset - 50, spec.name
        assert bulk.getData(servo.id, spec.address("Present Temperature"), 1) == 30, spec.name
        assert h.clearMultiTurn(port, servo.id) == (COMM_SUCCESS, 0), spec.name
        rdt = spec.register("Return Delay Time")
        assert h.write1ByteTxRx(port, servo.id, rdt.address, 10) == (COMM_SUCCESS, 0), spec.name
        assert h.factoryReset(port, servo.id, 0x02) == (COMM_SUCCESS, 0), spec.name
        assert h.read1ByteTxRx(port, servo.id, rdt.address) == (rdt.default, COMM_SUCCESS, 0), spec.name
        assert h.read1ByteTxRx(port, servo.id, spec.address("LED")) == (0, COMM_SUCCESS, 0), spec.name
        assert h.write1ByteTxRx(port, servo.id, spec.address("LED"), 1) == (COMM_SUCCESS, 0)
        assert h.reboot(port, servo.id) == (COMM_SUCCESS, 0), spec.name
        assert h.read1ByteTxRx(port, servo.id, spec.address("LED")) == (0, COMM_SUCCESS, 0), spec.name  # RAM reset
        assert h.ping(port, servo.id)[0] == servo.model
