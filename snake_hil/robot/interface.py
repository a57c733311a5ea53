"""The robot as the run loop sees it: one lifecycle for every run mode.

``configure(events, controller)`` (where to log, the controller to degrade) ->
``open_records(run_dir)`` (what the robot writes beside the log: ground truth, a CAN trace) ->
``record_packets(sink)`` (the wire's bytes for the recording, or None) -> ``activate()`` (the run
folder exists: on the wire, torque on) -> per tick ``measure()`` and ``apply(t, dt, out)`` ->
``deactivate()`` (on the wire: the safe stop; must not raise) -> ``summary()``.

Every step but measure and apply has a default that does nothing, so a mode implements only what
it has: the kinematic model, the PyBullet servo interface (direct), or
:class:`~snake_hil.robot.io.WiredRobot` on the wire. The loop calls each step explicitly
(:func:`snake_hil.loop.run_loop`); nothing is probed for.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from snake_hil.model.geometry import FloatArray

if TYPE_CHECKING:
    from snake_hil.control.controller import ControlOutput, PathTrackingController
    from snake_hil.control.safety import SafetySupervisor
    from snake_hil.scenario.faults import FaultPort

__all__ = ["RobotInterface"]


class RobotInterface(ABC):
    """One run's robot, simulated or physical (module docstring)."""

    #: the run mode's name, for the summary and the events
    run_mode: str = ""
    #: the robot's URDF for the run's recording (set by the mode that knows it)
    urdf: str | None = None

    @property
    def wall_clock(self) -> bool:
        """Paced by the wall clock (real time): mode decisions are then computed ahead in a worker."""
        return False

    #: the robot's own safety supervisor, which a live path's faults go to; None: the loop keeps one
    supervisor: SafetySupervisor | None = None
    #: where a script injects faults (the emulated robot's injector); None: nothing emulates the wire
    faults: FaultPort | None = None

    @property
    def mocap_source(self) -> Any:
        """The motion-capture source this robot reads (a live path's pointer comes from it), or None."""
        return None

    @property
    def protocol(self) -> int:
        """The Dynamixel protocol the recording decodes the wire's packets by (2 where there are none)."""
        return 2

    @property
    def servo_models(self) -> dict[int, Any] | None:
        """Each servo's register table by ID, for the recording's register names; None without a bus."""
        return None

    @property
    def can_layout(self) -> Any:
        """A CAN bus's PDO mapping and EDS, for the recording's frame names; None off CAN."""
        return None

    def configure(self, events: Callable[..., None], controller: PathTrackingController) -> None:  # noqa: B027
        """Where to log events, and the controller whose mode a fault holds."""

    def open_records(self, run_dir: Path) -> None:  # noqa: B027
        """The run folder exists: open what the robot writes beside the log."""

    def record_packets(self, sink: Callable[[tuple[str, bytes]], None] | None) -> None:  # noqa: B027
        """Hand the wire's bytes to the recording's ``sink`` from now on (None: keep none)."""

    def activate(self) -> None:  # noqa: B027
        """Start moving: called once the run folder exists (on the wire: torque on)."""

    @abstractmethod
    def measure(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(w, phi, psi) as the controller sees them."""

    @abstractmethod
    def apply(self, t: float, dt: float, out: ControlOutput) -> None:
        """Apply the controller's output (through the actuation stage) and advance one control period."""

    def truth(self) -> Any:
        """The plant's ground truth at the tick just applied (a plant in this process), for the recording."""
        return None

    def summary(self) -> dict[str, Any]:
        """Figures of this robot for summary.json (called after deactivate)."""
        return {}

    def deactivate(self) -> None:  # noqa: B027
        """Stop the robot (on the wire: the safe stop) and release it. Must not raise."""
