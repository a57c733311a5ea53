"""The one emulated-robot builder: the PyBullet plant, the devices of the wiring's bus on its
joints, the motion-capture frames of its head and the scenario's fault injectors.

Lockstep (one process, a virtual clock), the plant process of ``snake-hil hil`` (another process,
the wall clock) and ``snake-hil drive`` (lockstep paced by the wall clock) build their robot here;
they differ only in the transport (:mod:`snake_hil.emulator.devices`) and in who advances time.
The controller side never imports this module.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from snake_hil.clock import Clock
from snake_hil.emulator.devices import EmulatedDevices, devices_for
from snake_hil.emulator.faults import FaultInjector
from snake_hil.run_setup import RunSetup
from snake_hil.scenario import Scenario
from snake_hil.scenario.draw import RunDraw, draw

__all__ = ["EmulatedRobot"]

log = logging.getLogger(__name__)


class EmulatedRobot:
    """One run's simulated robot: ``plant``, ``devices`` (served on ``transport``), ``run`` (what the
    run's seed drew) and :meth:`fault_injector`. ``lock``: every joint handle holds it (the devices'
    thread against the physics loop of a plant process). Closed with :meth:`close`."""

    def __init__(self, scenario: Scenario, setup: RunSetup, wiring: Any, transport: str, clock: Clock | None = None,
                 lock: threading.Lock | threading.RLock | None = None, before_serving: Callable[[], None] | None = None,
                 **device_options: Any) -> None:
        """``before_serving``: called once the plant is loaded and put down, before any device is
        served (the plant process asks for real-time priority there)."""
        from snake_hil.sim.world import plant_for

        self.scenario = scenario
        self.wiring = wiring
        self.run: RunDraw = draw(scenario)
        self.plant = plant_for(scenario, self.run, setup.obstacle_solids())
        self.devices: EmulatedDevices | None = None
        try:
            q0, psi0, _ = setup.start_posture()
            self.plant.put_down(q0 + np.asarray(self.run.start_offset), psi0)
            if before_serving is not None:
                before_serving()
            handles = {name: self.plant.servos.handle(name) for name in self.plant.servos.names}
            backends = handles if lock is None else {name: _Locked(h, lock) for name, h in handles.items()}
            if lock is not None:
                device_options.setdefault("serving_lock", lock)
            device_options.setdefault("latency_timer", self.run.physics.latency_timer)
            self.devices = devices_for(wiring, backends, transport, clock, **device_options)
        except BaseException:
            self.close()
            raise

    def fault_injector(self, maker: Any, events: Callable[..., None] | None = None) -> FaultInjector:
        """The scenario's faults on these devices and on the mocap frame ``maker``."""
        assert self.devices is not None
        return FaultInjector(self.scenario.faults, maker=maker, events=events, seeds=self.run.fault_seeds,
                             seed_of=self.run.fault_seed, **self.devices.injector_targets())

    def close(self) -> None:
        """Stop the devices, then the plant. Never raises."""
        if self.devices is not None:
            try:
                self.devices.stop()
            except Exception:
                log.exception("emulated robot: error stopping the devices")
            self.devices = None
        self.plant.close()


class _Locked:
    """A servo handle whose calls hold the plant's lock (the bus thread vs the physics loop)."""

    def __init__(self, handle: Any, lock: threading.Lock | threading.RLock) -> None:
        self._handle = handle
        self._lock = lock

    def __getattr__(self, name: str) -> Any:
        attribute = getattr(self._handle, name)
        if not callable(attribute):
            with self._lock:
                return getattr(self._handle, name)

        def locked(*args: Any, **kwargs: Any) -> Any:
            with self._lock:
                return attribute(*args, **kwargs)

        return locked
