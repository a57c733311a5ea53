"""The controller's chain client through the SDK: start-up checks, limits, dry run, safe stop."""

import numpy as np
import pytest

from snake_hil.clock import VirtualClock
from snake_hil.emulator.dynamixel.bus import EmulatedBus
from snake_hil.emulator.dynamixel.chain import TimingModel
from snake_hil.emulator.dynamixel.ports import in_process_url
from snake_hil.robot.chain import ChainError, JointCommand
from snake_hil.robot.dynamixel import DynamixelChain
from snake_hil.wire.wiring import BusWiring, ServoWiring, default_wiring


def chain_on(bus: EmulatedBus, **kwargs) -> DynamixelChain:
    chain = DynamixelChain(bus.wiring, in_process_url(bus.chain, VirtualClock(), bus.wiring.baud), 6, **kwargs)
    chain.open()
    return chain


def test_start_sets_modes_and_torque_and_stop_turns_it_off() -> None:
    bus = EmulatedBus(default_wiring(6), timing=TimingModel(enabled=False))
    chain = chain_on(bus, yaw_command="position")
    assert chain.check() == {i: 311 for i in range(1, 11)}
    chain.start()
    assert [bus.read_register(i, "Operating Mode") for i in range(1, 11)] == [3] * 5 + [1] * 5
    assert all(bus.read_register(i, "Torque Enable") == 1 for i in range(1, 11))
    assert all(bus.read_register(i, "Return Delay Time") == 0 for i in range(1, 11))
    chain.stop()
    assert all(bus.read_register(i, "Torque Enable") == 0 for i in range(1, 11))


def test_the_chain_sends_what_the_actuation_stage_limited() -> None:
    """The limits live in the actuation stage (every mode); the chain encodes its commands."""
    from dataclasses import replace

    from snake_hil.control.controller import ControlOutput
    from snake_hil.model.geometry import ChainGeometry
    from snake_hil.robot.actuation import ActuationStage
    from snake_hil.scenario import load_scenario
    from tests.paths import ROOT

    scenario = load_scenario(ROOT / "scenarios" / "paper_n6_case2.toml")
    scenario = replace(scenario, safety=replace(scenario.safety, max_joint_speed=1.0, yaw_limit=0.5, pitch_limit=0.2))
    stage = ActuationStage(scenario, ChainGeometry(6), pitch_joints=False)
    bus = EmulatedBus(default_wiring(6), timing=TimingModel(enabled=False))
    chain = chain_on(bus, yaw_command="velocity", limits=stage.limits)
    reading = chain.start()

    def send(u: float) -> None:
        out = ControlOutput(u=np.full(5, u), sigma=1, grounded=(2, 3, 4, 5, 6), mask=np.ones(5, dtype=bool),
                            phi_d=np.zeros(5), w_d=np.zeros(3), f=np.zeros(6), d=0.0, k=0.0)
        last = chain.last_reading
        chain.write(stage.command(0.0, 0.02, np.zeros(3), last.phi, last.psi, out))

    send(10.0)
    unit = 0.229 * 2 * np.pi / 60
    assert bus.read_register(1, "Goal Velocity") == int(1.0 / unit)  # clamped to 1 rad/s, never rounded above
    assert reading.ok
    bus.ideal[2].set_goal_position(0.6)  # joint 2 beyond its 0.5 rad limit
    bus.ideal[2]._position = 0.6
    chain.feedback.reset()  # the joint was moved by hand, not by the chain
    chain.read()
    send(0.5)
    assert bus.read_register(2, "Goal Velocity") == 0  # would push further out: refused
    assert bus.read_register(3, "Goal Velocity") != 0
    send(-0.5)
    assert bus.read_register(2, "Goal Velocity") < 0  # moving back in is allowed


def test_missing_servo_and_wrong_model_are_named() -> None:
    bus = EmulatedBus(default_wiring(6), timing=TimingModel(enabled=False))
    servos = (*default_wiring(6).servos, ServoWiring(42, 311, "pitch7"))
    wiring = BusWiring("sim", 1_000_000, 2, servos, "extra.toml")
    chain = DynamixelChain(wiring, in_process_url(bus.chain, VirtualClock(), wiring.baud), 6)
    chain.servos.append(servos[-1])
    chain.open()
    with pytest.raises(ChainError, match="servo ID 42 \\(pitch7\\) does not answer"):
        chain.check()
    bus.device(3).spec = type(bus.device(3).spec)(312, "other", 2, 1, bus.device(3).spec.registers, True)
    with pytest.raises(ChainError, match="servo ID 3 \\(yaw3\\) is model 312"):
        chain_on(bus).check()


def test_dry_run_reads_without_torque(capsys) -> None:
    from snake_hil.cli import main

    with EmulatedBus(default_wiring(6)) as bus:
        assert main(["run", "scenarios/paper_n6_case2.toml", "--port", bus.port, "--dry-run"]) == 0
        out = capsys.readouterr().out
        assert "10 servos answer" in out
        assert "torque was not enabled" in out
        assert all(bus.read_register(i, "Torque Enable") == 0 for i in range(1, 11))


def test_a_port_that_does_not_exist_is_one_clear_line(capsys) -> None:
    from snake_hil.cli import main

    assert main(["run", "scenarios/paper_n6_case2.toml", "--port", "/dev/no-such-port", "--dry-run"]) == 2
    assert "cannot open port /dev/no-such-port" in capsys.readouterr().err


@pytest.mark.parametrize("yaw_command", ["velocity", "position"])
def test_protocol1_chain_falls_back_to_what_the_sdk_has(yaw_command: str) -> None:
    bus = EmulatedBus(default_wiring(6, protocol=1), timing=TimingModel(enabled=False))
    clock = VirtualClock()
    chain = DynamixelChain(bus.wiring, in_process_url(bus.chain, clock, bus.wiring.baud), 6, yaw_command=yaw_command)
    chain.open()
    assert chain.check() == {i: 310 for i in range(1, 11)}
    start = chain.start()
    assert start.ok
    # every joint in joint mode (never wheel mode), its angle limits the joint limits (1.9 / 0.3 rad)
    unit = 2 * np.pi / 4096
    assert bus.read_register(1, "CW Angle Limit") == round(2048 - 1.9 / unit)
    assert bus.read_register(1, "CCW Angle Limit") == round(2048 + 1.9 / unit)
    assert bus.read_register(6, "CW Angle Limit") == round(2048 - 0.3 / unit)
    assert bus.read_register(6, "CCW Angle Limit") == round(2048 + 0.3 / unit)
    for k in range(10):  # the goals of position-commanded yaw joints move at 0.2 rad/s as well
        chain.write(JointCommand(np.full(5, 0.2), np.full(5, -0.1), start.phi + 0.2 * 0.02 * (k + 1), 0.02))
        clock.advance(0.02)
        bus.chain.tick(clock.now())
    reading = chain.read()
    assert reading.ok
    assert np.all(reading.phi > start.phi + 0.02)  # yaw joints moved forwards
    assert np.all(reading.psi < start.psi - 0.005)  # pitch joints backwards
    chain.stop()
    assert all(bus.read_register(i, "Torque Enable") == 0 for i in range(1, 11))


def test_a_busy_port_is_one_clear_line(capsys) -> None:
    from snake_hil.cli import main

    with EmulatedBus(default_wiring(6)) as bus:
        holder = DynamixelChain(bus.wiring, bus.port, 6)
        holder.open()
        try:
            assert main(["run", "scenarios/paper_n6_case2.toml", "--port", bus.port, "--dry-run"]) == 2
            assert f"port {bus.port} is busy" in capsys.readouterr().err
        finally:
            holder.close()
        assert main(["run", "scenarios/paper_n6_case2.toml", "--port", bus.port, "--dry-run"]) == 0  # released


@pytest.mark.slow
@pytest.mark.parametrize("streams", [False, True])
def test_a_mocap_host_that_does_not_answer_stops_before_torque(capsys, tmp_path, streams: bool) -> None:
    import socket

    from snake_hil.cli import main
    from snake_hil.emulator.natnet.server import MocapConfig, NatNetServer
    from snake_hil.emulator.natnet.sources import ScriptedPose

    pose = ScriptedPose("static")
    pose.set_pose([0.0, 0.0, 0.0])
    with EmulatedBus(default_wiring(6)) as bus:
        if streams:  # answers the handshake, but its rigid body 7 is not the one the controller tracks
            with NatNetServer(MocapConfig(command_port=0, data_port=0, rigid_body_id=7), pose) as server:
                code = main(["run", "scenarios/paper_n6_case2.toml", "--port", bus.port,
                             "--mocap", f"127.0.0.1:{server.command_port}", "--no-plots", "--out", str(tmp_path)])
            expected = "sent no tracked pose of rigid body 1"
        else:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
                silent.bind(("127.0.0.1", 0))  # a port where nobody answers
                code = main(["run", "scenarios/paper_n6_case2.toml", "--port", bus.port,
                             "--mocap", f"127.0.0.1:{silent.getsockname()[1]}", "--no-plots", "--out", str(tmp_path)])
            expected = "no NatNet server answered"
        assert code == 2
        assert expected in capsys.readouterr().err
        assert all(bus.read_register(i, "Torque Enable") == 0 for i in range(1, 11))  # nothing moved
        assert not list(tmp_path.iterdir())  # and no run folder was started


def test_a_signal_inside_an_exchange_does_not_leave_the_port_busy_for_the_safe_stop() -> None:
    """Ctrl-C or SIGTERM raised while the SDK waits for a reply (it marks the port in use between
    sending and receiving): the safe stop must still reach and confirm every servo."""
    bus = EmulatedBus(default_wiring(6), timing=TimingModel(enabled=False))
    chain = chain_on(bus, yaw_command="position")
    chain.start()
    chain.read()
    receive = chain.port.readPort

    def interrupted(length: int) -> bytes:
        chain.port.readPort = receive  # once
        raise KeyboardInterrupt

    chain.port.readPort = interrupted
    with pytest.raises(KeyboardInterrupt):
        chain.read()
    assert chain.port.is_using is False
    report = chain.stop()
    assert report.not_stopped == ()
    assert sorted(report.stopped) == list(range(1, 11))
    assert all(bus.read_register(i, "Torque Enable") == 0 for i in range(1, 11))
