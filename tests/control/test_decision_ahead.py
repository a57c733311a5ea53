"""Mode decisions computed ahead of their switching time (``[controller] decision = "ahead"``)."""

import dataclasses
import math
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from snake_hil.config import ConfigError
from snake_hil.control import controller as controller_module
from snake_hil.control.controller import DECISION_NICENESS, PathTrackingController
from snake_hil.model.kernels import TickKernels
from snake_hil.run_modes.kinematic import run_kinematic
from snake_hil.run_setup import RunSetup
from snake_hil.runs import read_events
from snake_hil.scenario.sections import ControllerConfig


def _with_decision(setup: RunSetup, decision: str, duration: float = 10.0) -> RunSetup:
    scenario = setup.scenario.with_duration(duration)
    scenario = dataclasses.replace(scenario, controller=dataclasses.replace(scenario.controller, decision=decision))
    return dataclasses.replace(setup, scenario=scenario)


def test_ahead_on_a_virtual_clock_reproduces_the_decisions_at_the_switching_time(setup_n8: RunSetup,
                                                                                 tmp_path: Path) -> None:
    """On the kinematic plant the prediction to t_k is the plant itself: same modes, same log."""
    folders = {}
    for decision in ("at_switch", "ahead"):
        setup = _with_decision(setup_n8, decision)
        result = run_kinematic(setup.scenario, tmp_path / decision, setup=setup)
        assert result.summary["decision_timing"] == decision
        folders[decision] = result.run_dir
    logs = [(folder / "log.csv").read_text() for folder in folders.values()]
    assert logs[0] == logs[1]
    ahead = [e for e in read_events(folders["ahead"]) if e["event"] in ("mode_switch", "mode_kept")]
    at_switch = [e for e in read_events(folders["at_switch"]) if e["event"] in ("mode_switch", "mode_kept")]
    assert [(e["t"], e["to"]) for e in ahead] == [(e["t"], e["to"]) for e in at_switch]
    assert all(e["predicted_cost"] == s["predicted_cost"] for e, s in zip(ahead, at_switch, strict=True))
    for event in ahead[1:]:
        assert event["started_t"] == pytest.approx(event["t"] - 0.2, abs=1e-9)
        assert event["late_ticks"] == 0
        assert event["prediction_error"] == {"head_m": 0.0, "theta_h_rad": 0.0, "phi_max_rad": 0.0}
        assert event["w_predicted"] != event["w_measured"]  # it did move in those 0.2 s


def test_the_loop_does_not_wait_for_a_late_decision(setup_n6: RunSetup) -> None:
    """A decision still computing at t_k leaves the mode alone; it is applied when it is done."""
    config = dataclasses.replace(setup_n6.scenario.controller, decision_lead=0.2)
    controller = PathTrackingController(setup_n6.geom, config, setup_n6.reference)
    controller.decide_ahead(0.02, in_worker=True)
    kernels = TickKernels(setup_n6.geom)
    gate = threading.Event()
    real_decide = controller._decide

    def held_decide(*args):  # the real decision, held back until the loop has passed t_k
        assert gate.wait(10.0)
        return real_decide(*args)

    q = setup_n6.reference.sample(0.0).q_d.copy()
    outputs = []
    try:
        for tick in range(110):  # to t = 2.18 s; the decision for t = 2 is released at t = 2.1
            t = tick * 0.02
            if tick == 105:
                gate.set()
                while controller.deciding:
                    time.sleep(0.001)
            out = controller.step(t, q[:3], q[3:])
            controller._decide = held_decide  # from t = 2 s on (t = 0 is decided on the spot)
            outputs.append((t, out))
            q = kernels.step_zoh(q, out.u, out.mask, 0.02)
    finally:
        gate.set()
        controller.close()
    assert not [thread for thread in threading.enumerate() if thread.name.startswith("mode-decision")]
    applied = [(t, out) for t, out in outputs if out.selection is not None]
    assert [t for t, _ in applied] == pytest.approx([0.0, 2.1])
    first, late = applied[0][1].decision, applied[1][1].decision
    assert first is not None
    assert first.started_t == 0.0  # t = 0 has no past: decided on the spot
    assert late is not None
    assert (late.t_k, late.late_ticks) == (2.0, 5)
    assert late.started_t == pytest.approx(1.8)
    assert {out.sigma for t, out in outputs if 0 < t < 2.1 - 1e-9} == {applied[0][1].sigma}


def test_begin_decides_t0_before_the_clock(setup_n6: RunSetup) -> None:
    controller = PathTrackingController(setup_n6.geom, setup_n6.scenario.controller, setup_n6.reference)
    controller.decide_ahead(0.02, in_worker=True)
    q = setup_n6.reference.sample(0.0).q_d
    try:
        controller.begin(q[:3], q[3:])
        assert not controller.deciding  # done before returning
        out = controller.step(0.0, q[:3], q[3:])
        assert out.selection is not None
        assert out.decision is not None
        assert out.decision.late_ticks == 0
        reference = PathTrackingController(setup_n6.geom, setup_n6.scenario.controller, setup_n6.reference)
        assert out.sigma == reference.step(0.0, q[:3], q[3:]).sigma
        np.testing.assert_array_equal(out.u, reference.step(0.0, q[:3], q[3:]).u)
    finally:
        controller.close()


@pytest.mark.skipif(not hasattr(os, "setpriority"), reason="per-thread nice values are a Linux feature")
def test_the_worker_yields_the_cpu_to_the_loop_and_leaves_it_a_core(setup_n6: RunSetup) -> None:
    controller = PathTrackingController(setup_n6.geom, setup_n6.scenario.controller, setup_n6.reference)
    controller.decide_ahead(0.02, in_worker=True)
    try:
        assert controller._worker is not None
        worker_nice = controller._worker.submit(lambda: os.getpriority(os.PRIO_PROCESS, threading.get_native_id()))
        loop_nice = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        assert worker_nice.result(5.0) == min(19, loop_nice + DECISION_NICENESS)
        assert controller._selection.threads == max(1, (os.cpu_count() or 1) - 1)
        assert controller.decisions_submitted == 0
        q = setup_n6.reference.sample(0.0).q_d
        controller.begin(q[:3], q[3:])
        assert controller.decisions_submitted == 1
    finally:
        controller.close()


def test_an_auto_lead_on_the_wall_clock_comes_from_the_slowest_probe_decision(
        setup_n6: RunSetup, monkeypatch: pytest.MonkeyPatch) -> None:
    """2.5 times the slowest of three probe decisions plus two periods, in whole periods, at least 0.1 s;
    a decision slower than the switching period allows is cut to two periods short of it."""
    assert setup_n6.scenario.controller.decision_lead == "auto"  # the default
    real_select = controller_module.select_mode
    for switch_period, hold_s in ((2.0, 0.0), (2.0, 0.06), (0.2, 0.1)):
        probes: list[int] = []

        def slow_select(*args, hold_s=hold_s, probes=probes):
            probes.append(1)
            time.sleep(hold_s)  # a decision that takes at least this long
            return real_select(*args)

        monkeypatch.setattr(controller_module, "select_mode", slow_select)
        config = dataclasses.replace(setup_n6.scenario.controller, switch_period=switch_period, prediction_dt=0.1)
        controller = PathTrackingController(setup_n6.geom, config, setup_n6.reference)
        try:
            controller.decide_ahead(0.02, in_worker=True)
        finally:
            controller.close()
        probe = controller.lead_probe_s
        assert probe is not None
        assert probe >= hold_s
        assert len(probes) == controller_module.AUTO_LEAD_PROBES
        wanted = max(controller_module.AUTO_LEAD_FLOOR, controller_module.AUTO_LEAD_MARGIN * probe + 2 * 0.02)
        expected_ticks = min(math.ceil(wanted / 0.02 - 1e-9), round(switch_period / 0.02) - 2)
        assert controller.decision_lead_s == pytest.approx(expected_ticks * 0.02)
        if switch_period == 0.2:
            assert controller.decision_lead_s == pytest.approx(0.16)  # cut: the probe wanted 0.29 s or more
        elif hold_s == 0.0:
            assert controller.decision_lead_s >= controller_module.AUTO_LEAD_FLOOR


def test_an_auto_lead_on_a_virtual_clock_is_fixed_and_a_set_lead_is_kept(setup_n6: RunSetup) -> None:
    for lead, expected in (("auto", controller_module.VIRTUAL_CLOCK_LEAD), (0.33, 0.34)):
        config = dataclasses.replace(setup_n6.scenario.controller, decision_lead=lead)
        controller = PathTrackingController(setup_n6.geom, config, setup_n6.reference)
        controller.decide_ahead(0.02, in_worker=False)
        assert controller.lead_probe_s is None
        assert controller.decision_lead_s == pytest.approx(expected)  # rounded up to whole periods


@pytest.mark.parametrize(
    ("changes", "key"),
    [({"decision": "sometimes"}, "decision"), ({"decision_lead": 0.0}, "decision_lead"),
     ({"decision_lead": 2.0}, "decision_lead"), ({"decision_lead": "soon"}, "decision_lead")],
)
def test_decision_settings_are_validated(changes: dict, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        ControllerConfig(**changes)
    assert err.value.field == key
