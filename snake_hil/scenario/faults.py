"""The ``[[faults]]`` of a scenario: what may be declared (the schema). Pure data.

::

    [[faults]]
    kind = "bus_drop"    # see FAULT_KINDS
    at = 20.0            # start [s]
    duration = 1.0       # [s] (the open-ended kinds, snake-hil check --fault-kinds: until the end unless given)
    servo = 3            # bus and CAN faults: only this servo ID / CANopen node (unset: every one)
    probability = 1.0    # per status packet / frame inside the window (< 1: random, seeded)
    value = 0.02         # bus_latency / mocap_latency: extra delay [s]; mocap_noise: position sigma [m]
    seed = 0

Faults act on the wire, inside the emulators (:mod:`snake_hil.emulator.faults`: one class per
kind), so the controller sees them exactly as it would on the robot; how it reacts is its safety
policy (:mod:`snake_hil.control.safety`). A controller that dies needs no injection: kill it.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

from snake_hil.config import ConfigError, require_choice


@dataclass(frozen=True)
class FaultKind:
    """What a scenario may say about one kind of fault, and what it does (for docs and errors)."""

    #: "bus" (the Dynamixel link and its servos), "can" (the CAN wire and its CiA 402 drives) or
    #: "mocap" (the NatNet stream)
    target: str
    #: what the fault does, in one line
    summary: str
    #: what ``value`` means, if the kind needs one (> 0)
    value: str | None = None
    #: ``duration`` may be left out: the fault lasts to the end of the run
    open_ended: bool = False


#: every kind a scenario may declare; each has one injector class in snake_hil.emulator.faults
FAULT_KINDS: dict[str, FaultKind] = {
    "bus_drop": FaultKind("bus", "status packets are lost"),
    "bus_truncate": FaultKind("bus", "status packets arrive cut in half"),
    "bus_corrupt": FaultKind("bus", "one byte of each status packet is flipped (bad CRC)"),
    "bus_latency": FaultKind("bus", "status packets start late", value="extra delay [s]"),
    "bus_position_forged": FaultKind("bus", "replies to Present Position carry the position plus value, with a "
                                            "valid CRC (a glitching encoder): refused as implausible feedback",
                                     value="offset [rad]"),
    "bus_blackout": FaultKind("bus", "no byte gets through either way (loose cable, hung adapter): the "
                                     "servos' Bus Watchdog expires and they refuse goals until re-armed"),
    "servo_silent": FaultKind("bus", "the servo stops answering (and silences the servos after it in a "
                                     "chained read)"),
    "servo_overload": FaultKind("bus", "Overload Error: Alert set, torque off until REBOOT", open_ended=True),
    "can_frame_drop": FaultKind("can", "frames a drive sends never reach the controller (its receive queue "
                                       "overran): a missing TPDO is a failed read"),
    "can_position_forged": FaultKind("can", "a drive's TPDO1 carries its position plus value (a forged or "
                                            "glitching frame): refused as implausible feedback",
                                     value="offset [rad]"),
    "can_corrupt": FaultKind("can", "a drive's frames are destroyed on the wire (an error frame; the drive sends "
                                    "again, its error counter climbing to bus-off, back when the fault ends)"),
    "can_node_silent": FaultKind("can", "the drive sends nothing, its heartbeat included (node lost), and hears "
                                        "nothing; back, its heartbeat consumer may have stopped it"),
    "can_bus_off": FaultKind("can", "32 error frames, then the drive (unset: every drive) is off the bus: it hears "
                                    "and sends nothing, its heartbeat consumer stops it (0x8130); back, EMCY 0x8140"),
    "can_emcy_overload": FaultKind("can", "the drive reports an overload (EMCY 0x2310, continuous over-current) and "
                                          "stays in fault until reset", open_ended=True),
    "mocap_dropout": FaultKind("mocap", "frames report the rigid body as not tracked (last pose held)"),
    "mocap_freeze": FaultKind("mocap", "the same datagram is sent again and again"),
    "mocap_noise": FaultKind("mocap", "a burst of position noise (and 10x the yaw noise)",
                             value="position sigma [m]"),
    "mocap_latency": FaultKind("mocap", "frames leave late", value="extra delay [s]"),
    "mocap_lost": FaultKind("mocap", "the rigid body is lost for good", open_ended=True),
}
BUS_KINDS = tuple(kind for kind, info in FAULT_KINDS.items() if info.target == "bus")
CAN_KINDS = tuple(kind for kind, info in FAULT_KINDS.items() if info.target == "can")
MOCAP_KINDS = tuple(kind for kind, info in FAULT_KINDS.items() if info.target == "mocap")


@dataclass(frozen=True)
class FaultSpec:
    """One declared fault."""

    #: what goes wrong, one of the fault kinds (``snake-hil check --fault-kinds``)
    kind: str
    #: when it starts, from the run's t = 0 (torque on) [s]
    at: float = 0.0
    #: how long it lasts [s]; unset: to the end of the run (only the kinds that allow it)
    duration: float | None = None
    #: bus and CAN faults: only this servo ID or CANopen node (unset: every one)
    servo: int | None = None
    #: below 1: the fault hits each packet or frame inside its window with this probability, seeded
    probability: float = 1.0
    #: the kind's value, where it takes one: what it means and its unit depend on the kind (an extra delay in s, a
    #: noise sigma in m, a position offset in rad: see the fault kinds)
    value: float | None = None
    #: the fault's own random stream, combined with [run] seed
    seed: int = 0

    def __post_init__(self) -> None:
        require_choice(self, "kind", tuple(FAULT_KINDS))
        kind = FAULT_KINDS[self.kind]
        if self.at < 0:
            raise ConfigError("at", self.at, "must be >= 0")
        if self.duration is not None and not self.duration > 0:
            raise ConfigError("duration", self.duration, "must be > 0")
        if not 0 < self.probability <= 1:
            raise ConfigError("probability", self.probability, "must be in (0, 1]")
        if kind.value is not None and (self.value is None or self.value <= 0):
            raise ConfigError("value", self.value, f"{self.kind} needs a value > 0 ({kind.value})")
        if self.duration is None and not kind.open_ended:
            raise ConfigError("duration", self.duration, f"{self.kind} needs a duration")
        if self.servo is not None:
            if kind.target == "mocap":
                raise ConfigError("servo", self.servo, f"{self.kind} is a mocap fault: it has no servo")
            if not 0 <= self.servo <= 252:
                raise ConfigError("servo", self.servo, "must be a servo ID 0..252")

    @property
    def end(self) -> float:
        return math.inf if self.duration is None else self.at + self.duration

    def active(self, t: float) -> bool:
        return self.at <= t < self.end


def check_fault_servos(faults: tuple[FaultSpec, ...], servo_ids: list[int], wiring_source: str) -> None:
    """Every fault that names a servo must name one on the bus (raises ConfigError naming both)."""
    for index, fault in enumerate(faults):
        if fault.servo is not None and fault.servo not in servo_ids:
            raise ConfigError(f"faults #{index + 1} servo", fault.servo,
                              f"no servo with this ID in {wiring_source} (IDs {sorted(servo_ids)})")


class FaultPort(ABC):
    """Where a script's faults go while a run goes (:meth:`snake_hil.api.Session.inject`): the
    emulated robot's fault injector, in this process (lockstep) or in the plant process (hil).

    A fault injected here acts exactly as one declared in the scenario whose ``at`` is the time of
    the injector's next check (the next physics step: lockstep; the plant's next step: hil), and it
    draws its random stream as the next declared fault would. A robot on the wire that nothing
    emulates has no fault port."""

    @abstractmethod
    def inject(self, spec: FaultSpec) -> int:
        """Start ``spec`` at the next check (its ``at`` is replaced by that time); its number."""

    @abstractmethod
    def clear(self, number: int) -> None:
        """End fault ``number`` at the next check (a fault already over: nothing)."""

    def began(self, number: int) -> float | None:
        """The run time fault ``number`` took effect at, once it has (None: not yet, or not known here)."""
        return None
