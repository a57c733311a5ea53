"""One emulated CiA 402 servo drive on CANopen: NMT slave with boot-up and heartbeat, SDO server,
PDOs mapped by SDO, SYNC consumer, EMCY producer, the 402 state machine and four modes of
operation, driving a servo backend in SI units (the plant's joint, or an ideal servo).

Frames in and out are (COB-ID, data) pairs; :class:`~snake_hil.emulator.canopen.chain.CanDriveChain`
carries them over python-can. The object dictionary comes from the drive's EDS
(:func:`snake_hil.wire.canopen.dictionary.load_eds`).

Modelled (CiA 301): NMT start / stop / pre-operational / reset node / reset communication (each
reset sends a boot-up); heartbeat at 0x1017 ms; SDO expedited and segmented upload and download
with the abort codes of CiA 301 (no block transfer: aborted as an unknown command specifier);
RPDO and TPDO communication (COB-ID, transmission type: synchronous 1..240 every n-th SYNC or
asynchronous 254/255 applied at once) and mapping (changed only while sub 0 is 0, checked against
the dictionary's mappable objects and the 64 bits of a frame) in pre-operational or operational;
synchronous RPDOs take effect at the next SYNC, TPDOs are sent on SYNC in operational only; EMCY
on a fault and on its reset (error code 0x0000). CiA 402: the state machine, quick stop (option
codes 0-4 end in switch on disabled, 5-8 stay in quick stop active), fault reaction and fault
reset; profile position (new set-point, target reached within ``TARGET_WINDOW`` counts), profile
velocity (profile acceleration), cyclic synchronous position and velocity; software position
limits (targets clamped); position, velocity and torque actual values. Units: counts of the motor's
encoder (``counts_per_rev`` per motor turn, ``gear_ratio`` motor turns per joint turn), counts/s,
torque in thousandths of 0x6076. The consumer heartbeat (0x1016): once its producer has been
heard, a silence longer than its time is a fault (0x8130, life guard / heartbeat error) -- the
CANopen analogue of a Dynamixel's Bus Watchdog. Not modelled: the backend's torque limit from
0x6072, homing, interpolated position, LSS, store/restore
parameters (0x1010/0x1011), the profile's deceleration (0x6084; the acceleration is used both ways).
"""

from __future__ import annotations

import contextlib
import logging
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass

from snake_hil.emulator.backend import JointBackend
from snake_hil.model.actuator import ActuatorMode
from snake_hil.wire.canopen import cia402
from snake_hil.wire.canopen.cia402 import Mode, State
from snake_hil.wire.canopen.dictionary import Entry, ObjectDictionary, load_eds
from snake_hil.wire.canopen.protocol import (
    COB_INVALID,
    HEARTBEAT_BASE,
    NMT_COB_ID,
    SDO_RX_BASE,
    SDO_TX_BASE,
    Abort,
    NmtCommand,
    NmtState,
    parse_mapping,
)
from snake_hil.wire.canopen.wiring import DriveWiring

log = logging.getLogger(__name__)

__all__ = ["TARGET_WINDOW", "DriveBackend", "DriveConfig", "EmulatedDrive"]

#: profile position: target reached within this many counts, at rest (a modelling choice)
TARGET_WINDOW = 20
#: at rest below this many counts per second
AT_REST = 50
#: error codes (CiA 301 / 402) of the faults the emulator raises
GENERIC_ERROR, HEARTBEAT_ERROR = 0x1000, 0x8130
_SEGMENT = 7  # data bytes per SDO segment
#: a late tick sends the heartbeats that fell due within this much of it; past it, one [s]
HEARTBEAT_CATCH_UP = 1.0

#: a frame to send: (COB-ID, data)
Send = Callable[[int, bytes], None]


@dataclass(frozen=True)
class DriveConfig:
    """Emulator-side settings of one drive (its wiring): node ID and the joint's encoder."""

    node_id: int
    counts_per_rev: int = 4096
    #: motor turns per joint turn
    gear_ratio: float = 1.0
    direction: int = 1
    #: counts at joint angle 0
    zero: int = 0

    def __post_init__(self) -> None:
        if not 1 <= self.node_id <= 127:
            raise ValueError(f"node ID {self.node_id} must be 1..127")
        if self.counts_per_rev <= 0 or not self.gear_ratio > 0 or self.direction not in (1, -1):
            raise ValueError(f"node {self.node_id}: counts_per_rev and gear_ratio must be > 0, direction 1 or -1")

    @classmethod
    def of(cls, drive: DriveWiring) -> DriveConfig:
        """The settings of a drive in a CANopen wiring file."""
        return cls(drive.id, drive.counts_per_rev, drive.gear_ratio, drive.direction, drive.zero)

    @property
    def counts_per_radian(self) -> float:
        return self.counts_per_rev * self.gear_ratio / (2.0 * math.pi)


#: what a drive moves (the Dynamixel emulator's backends fit)
DriveBackend = JointBackend


class SdoAbortError(Exception):
    def __init__(self, code: Abort) -> None:
        super().__init__(code)
        self.code = code


class EmulatedDrive:
    """A CiA 402 drive: feed it frames with :meth:`receive`, time with :meth:`tick`."""

    def __init__(self, config: DriveConfig, backend: DriveBackend, send: Send,
                 dictionary: ObjectDictionary | None = None) -> None:
        self.config = config
        self.backend = backend
        self._send = send
        self.od = dictionary or load_eds(config.node_id)
        self.values: dict[tuple[int, int], int | float | str] = {}
        self._event_sent: dict[int, tuple[bytes | None, float]] = {}  # event TPDO k -> (data, time) last sent
        self.nmt = NmtState.BOOT_UP
        self.state = State.NOT_READY_TO_SWITCH_ON
        #: fault hook: the drive sends nothing and takes nothing (a dead node)
        self.silent = False
        self._previous_controlword = 0
        self._pending_rpdo: dict[int, bytes] = {}
        self._sync_count: dict[int, int] = {}
        self._upload: tuple[bytes, int] | None = None  # segmented upload: data, next offset / toggle
        self._toggle = 0
        self._download: tuple[int, int, bytearray, int] | None = None  # index, sub, data so far, size
        self._last_heartbeat = -math.inf
        self._pp_target: int | None = None
        self._now = 0.0
        self._heard: dict[int, float] = {}  # heartbeat producer node -> when last heard
        self._heartbeat_lost = False
        #: bumped whenever the COB-IDs the drive listens to may have changed (SYNC, RPDOs, a reset)
        self.routing_version = 0
        self.boot()

    # --- NMT ------------------------------------------------------------------------------------
    def boot(self, communication_only: bool = False) -> None:
        """Power-on / reset node (every value back to its default) or reset communication (the
        0x1000-0x1FFF area only), then the boot-up message and pre-operational."""
        for key, entry in self.od.entries.items():
            if not communication_only or key[0] < 0x2000:
                self.values[key] = entry.default
        self.routing_version += 1
        self._previous_controlword = 0
        self._pending_rpdo.clear()
        self._sync_count.clear()
        self._upload = self._download = None
        if not communication_only:
            self._enter(State.NOT_READY_TO_SWITCH_ON)
            self._enter(State.SWITCH_ON_DISABLED)  # after the drive's own initialisation
        self.nmt = NmtState.PRE_OPERATIONAL
        self._emit(HEARTBEAT_BASE + self.config.node_id, bytes([NmtState.BOOT_UP]))
        self._last_heartbeat = -math.inf

    def _nmt_command(self, data: bytes) -> None:
        if len(data) != 2 or data[1] not in (0, self.config.node_id):
            return
        command = data[0]
        if command == NmtCommand.START:
            self.nmt = NmtState.OPERATIONAL
        elif command == NmtCommand.STOP:
            self.nmt = NmtState.STOPPED
        elif command == NmtCommand.ENTER_PRE_OPERATIONAL:
            self.nmt = NmtState.PRE_OPERATIONAL
        elif command == NmtCommand.RESET_NODE:
            self.boot()
        elif command == NmtCommand.RESET_COMMUNICATION:
            self.boot(communication_only=True)

    # --- frames --------------------------------------------------------------------------------
    def _emit(self, cob_id: int, data: bytes) -> None:
        if not self.silent:
            self._send(cob_id, data)

    def receive(self, cob_id: int, data: bytes) -> None:
        """One frame from the bus (every frame: the drive picks its own)."""
        if self.silent:
            return
        try:
            self._receive(cob_id, data)
            self._event_tpdos()
        except Exception:  # a malformed frame must never stop the chain
            log.exception("drive %d: error handling frame 0x%03X %s", self.config.node_id, cob_id, data.hex())

    def _event_tpdos(self) -> None:
        """Event-driven TPDOs (transmission type 254/255, NMT Operational): sent when their data
        changes, no sooner than the inhibit time (sub 3, 100 us) after the last, and at least every
        event timer (sub 5, ms; 0: never by time alone)."""
        if self.nmt != NmtState.OPERATIONAL:
            return
        refreshed = False
        for k in range(4):
            cob = int(self.values[(0x1800 + k, 1)])
            if cob & COB_INVALID or int(self.values[(0x1800 + k, 2)]) not in (254, 255):
                continue
            if not refreshed:
                self._refresh()
                refreshed = True
            data = self._tpdo_data(k)
            last_data, last_time = self._event_sent.get(k, (None, -math.inf))
            inhibit = int(self.values[(0x1800 + k, 3)]) * 1e-4
            timer = int(self.values[(0x1800 + k, 5)]) * 1e-3
            due = (data != last_data and self._now - last_time >= inhibit - 1e-9) or (
                timer > 0 and self._now - last_time >= timer - 1e-9)
            if due:
                self._event_sent[k] = (data, self._now)
                self._emit(cob & 0x7FF, data)

    def _receive(self, cob_id: int, data: bytes) -> None:
        node = self.config.node_id
        if cob_id == NMT_COB_ID:
            self._nmt_command(data)
        elif cob_id == int(self.values[(0x1005, 0)]) & 0x7FF:
            if self.nmt == NmtState.OPERATIONAL:
                self._on_sync()
        elif cob_id == SDO_RX_BASE + node:
            if self.nmt != NmtState.STOPPED and len(data) == 8:
                reply = self._sdo(data)
                if reply is not None:
                    self._emit(SDO_TX_BASE + node, reply)
        elif HEARTBEAT_BASE < cob_id <= HEARTBEAT_BASE + 127:
            producer = cob_id - HEARTBEAT_BASE
            self._heard[producer] = self._now
            if producer == (int(self.values[(0x1016, 1)]) >> 16) & 0x7F:
                self._heartbeat_lost = False  # the watched producer is back
        elif self.nmt == NmtState.OPERATIONAL:
            for k in range(4):
                cob = int(self.values[(0x1400 + k, 1)])
                if not cob & COB_INVALID and cob & 0x7FF == cob_id:
                    if int(self.values[(0x1400 + k, 2)]) <= 240:
                        self._pending_rpdo[k] = data  # takes effect at the next SYNC
                    else:
                        self._apply_rpdo(k, data)

    def tick(self, now: float) -> None:
        """Time passes: the heartbeat, and the drive's own transitions (a finished quick stop or
        fault reaction, a reached target)."""
        if self.silent:  # off the bus (bus-off, a dead node): its heartbeats meanwhile are lost, not late
            self._last_heartbeat = -math.inf
            return
        self._now = now
        self._watch_heartbeat(now)
        period = int(self.values[(0x1017, 0)]) / 1000.0
        if period > 0 and now - self._last_heartbeat >= period - 1e-9:
            # on the producer's own timer: a tick that comes late (its thread was not scheduled)
            # sends the heartbeats that fell due meanwhile, so their number keeps the period as a
            # drive's timer does; after a gap of more than HEARTBEAT_CATCH_UP it starts over from now
            if now - self._last_heartbeat > HEARTBEAT_CATCH_UP:
                self._last_heartbeat = now - period
            while now - self._last_heartbeat >= period - 1e-9:
                self._last_heartbeat += period
                self._emit(HEARTBEAT_BASE + self.config.node_id, bytes([int(self.nmt)]))
        self._progress()
        self._event_tpdos()

    def _watch_heartbeat(self, now: float) -> None:
        """Consumer heartbeat (0x1016 sub 1: producer node in bits 16-22, time in ms in bits 0-15):
        once the producer has been heard, silence longer than the time is a fault (0x8130)."""
        setting = int(self.values[(0x1016, 1)])
        producer, limit = (setting >> 16) & 0x7F, (setting & 0xFFFF) / 1000.0
        if not producer or not limit or self._heartbeat_lost:
            return
        heard = self._heard.get(producer)
        if heard is not None and now - heard > limit:
            self._heartbeat_lost = True
            log.warning("drive %d: no heartbeat from node %d for %.0f ms: fault", self.config.node_id, producer,
                        (now - heard) * 1000)
            self.raise_fault(HEARTBEAT_ERROR)

    def listens_to(self) -> set[int]:
        """The COB-IDs of the frames this drive takes besides NMT and heartbeats: SYNC, its SDO
        requests, its valid RPDOs."""
        cob_ids = {int(self.values[(0x1005, 0)]) & 0x7FF, SDO_RX_BASE + self.config.node_id}
        for k in range(4):
            cob = int(self.values[(0x1400 + k, 1)])
            if not cob & COB_INVALID:
                cob_ids.add(cob & 0x7FF)
        return cob_ids

    # --- PDOs ----------------------------------------------------------------------------------
    def _mapped(self, base: int, k: int) -> list[Entry]:
        count = int(self.values[(base + k, 0)])
        entries = []
        for sub in range(1, count + 1):
            index, subindex, _bits = parse_mapping(int(self.values[(base + k, sub)]))
            entry = self.od.entry(index, subindex)
            if entry is not None:
                entries.append(entry)
        return entries

    def _apply_rpdo(self, k: int, data: bytes) -> None:
        mapped = self._mapped(0x1600, k)
        if sum(entry.type.size or 0 for entry in mapped) > len(data):
            return  # a frame shorter than its mapping: ignored whole (CiA 301 says: EMCY 0x8210)
        offset = 0
        for entry in mapped:
            size = entry.type.size or 0
            value = entry.type.decode(data[offset : offset + size])
            offset += size
            with contextlib.suppress(SdoAbortError):  # a PDO has no answer: a refused value is dropped
                self._write(entry, value)

    def _on_sync(self) -> None:
        for k, data in sorted(self._pending_rpdo.items()):
            self._apply_rpdo(k, data)
        self._pending_rpdo.clear()
        self._refresh()
        for k in range(4):
            cob = int(self.values[(0x1800 + k, 1)])
            kind = int(self.values[(0x1800 + k, 2)])
            if cob & COB_INVALID or not 1 <= kind <= 240:
                continue
            count = self._sync_count.get(k, 0) + 1
            if count >= kind:
                count = 0
                self._emit(cob & 0x7FF, self._tpdo_data(k))
            self._sync_count[k] = count

    def _tpdo_data(self, k: int) -> bytes:
        return b"".join(entry.type.encode(self.values[(entry.index, entry.subindex)])
                        for entry in self._mapped(0x1A00, k))

    # --- SDO server ----------------------------------------------------------------------------
    def _sdo(self, request: bytes) -> bytes | None:
        command = request[0] >> 5
        index, subindex = struct.unpack_from("<HB", request, 1)
        try:
            if command == 1:
                return self._sdo_initiate_download(request, index, subindex)
            if command == 0:
                return self._sdo_download_segment(request)
            if command == 2:
                return self._sdo_initiate_upload(index, subindex)
            if command == 3:
                return self._sdo_upload_segment(request)
            if command == 4:  # abort from the client
                self._upload = self._download = None
                return None
            raise SdoAbortError(Abort.COMMAND_SPECIFIER)
        except SdoAbortError as abort:
            self._upload = self._download = None
            if command in (0, 3) and abort.code != Abort.COMMAND_SPECIFIER:
                index, subindex = self._last_target  # a segment names no object: the transfer's
            return struct.pack("<BHBI", 0x80, index, subindex, int(abort.code))

    _last_target: tuple[int, int] = (0, 0)

    def _lookup(self, index: int, subindex: int) -> Entry:
        self._last_target = (index, subindex)
        entry = self.od.entry(index, subindex)
        if entry is None:
            raise SdoAbortError(Abort.NO_SUBINDEX if self.od.has_object(index) else Abort.NO_OBJECT)
        return entry

    def _sdo_initiate_upload(self, index: int, subindex: int) -> bytes:
        entry = self._lookup(index, subindex)
        if not entry.readable:
            raise SdoAbortError(Abort.WRITE_ONLY)
        self._refresh(entry)
        data = entry.type.encode(self.values[(index, subindex)])
        if len(data) <= 4:
            return struct.pack("<BHB", 0x43 | ((4 - len(data)) << 2), index, subindex) + data.ljust(4, b"\0")
        self._upload = (data, 0)
        self._toggle = 0
        return struct.pack("<BHBI", 0x41, index, subindex, len(data))

    def _segment_toggle(self, request: bytes, transfer: object) -> int:
        """The toggle bit of a segment of ``transfer`` (aborted: no transfer open, or the bit did not alternate)."""
        if transfer is None:
            raise SdoAbortError(Abort.COMMAND_SPECIFIER)
        toggle = (request[0] >> 4) & 1
        if toggle != self._toggle:
            raise SdoAbortError(Abort.TOGGLE_BIT)
        return toggle

    def _sdo_upload_segment(self, request: bytes) -> bytes:
        toggle = self._segment_toggle(request, self._upload)
        assert self._upload is not None
        data, offset = self._upload
        chunk = data[offset : offset + _SEGMENT]
        last = offset + _SEGMENT >= len(data)
        self._upload = None if last else (data, offset + _SEGMENT)
        self._toggle ^= 1
        header = (toggle << 4) | ((_SEGMENT - len(chunk)) << 1) | (1 if last else 0)
        return bytes([header]) + chunk.ljust(_SEGMENT, b"\0")

    def _sdo_initiate_download(self, request: bytes, index: int, subindex: int) -> bytes:
        entry = self._lookup(index, subindex)
        if not entry.writable:
            raise SdoAbortError(Abort.READ_ONLY)
        expedited, sized = bool(request[0] & 0x02), bool(request[0] & 0x01)
        if expedited:
            length = 4 - ((request[0] >> 2) & 0x03) if sized else 4
            self._download_value(entry, request[4 : 4 + length])
            return struct.pack("<BHBI", 0x60, index, subindex, 0)
        size = struct.unpack_from("<I", request, 4)[0] if sized else -1
        self._download = (index, subindex, bytearray(), size)
        self._toggle = 0
        return struct.pack("<BHBI", 0x60, index, subindex, 0)

    def _sdo_download_segment(self, request: bytes) -> bytes:
        toggle = self._segment_toggle(request, self._download)
        assert self._download is not None
        index, subindex, data, size = self._download
        self._last_target = (index, subindex)
        unused = (request[0] >> 1) & 0x07
        data += request[1 : 8 - unused]
        self._toggle ^= 1
        if request[0] & 0x01:  # the last segment
            self._download = None
            if size >= 0 and len(data) != size:
                raise SdoAbortError(Abort.LENGTH)
            self._download_value(self._lookup(index, subindex), bytes(data))
        return bytes([0x20 | (toggle << 4)]) + b"\0" * 7

    def _download_value(self, entry: Entry, data: bytes) -> None:
        size = entry.type.size
        if size is not None and len(data) != size:
            raise SdoAbortError(Abort.LENGTH)
        self._write(entry, entry.type.decode(data), from_sdo=True)

    # --- writes and their effects ---------------------------------------------------------------
    def _write(self, entry: Entry, value: int | float | str, from_sdo: bool = False) -> None:
        """Store a value with its checks and side effects (raises SdoAbortError)."""
        if isinstance(value, int):
            if entry.low is not None and value < entry.low:
                raise SdoAbortError(Abort.VALUE_TOO_LOW)
            if entry.high is not None and value > entry.high:
                raise SdoAbortError(Abort.VALUE_TOO_HIGH)
        key = (entry.index, entry.subindex)
        index = entry.index
        if 0x1600 <= index <= 0x1603 or 0x1A00 <= index <= 0x1A03:
            self._check_mapping(entry, int(value))
        if index == 0x6060 and value not in (0, *(int(m) for m in Mode)):
            raise SdoAbortError(Abort.VALUE_RANGE)
        self.values[key] = value
        if index == 0x1005 or 0x1400 <= index <= 0x1403:
            self.routing_version += 1
        if key == (0x1016, 1):  # a new consumer setting: monitoring starts at the next heartbeat heard
            self._heard.pop((int(value) >> 16) & 0x7F, None)
            self._heartbeat_lost = False
        if index == 0x6040:
            self._on_controlword(int(value))
        elif index == 0x6060:
            self.values[(0x6061, 0)] = value
            self._apply_mode()
        elif index in (0x60FF, 0x607A, 0x6081, 0x6083):
            self._apply_targets()

    def _check_mapping(self, entry: Entry, value: int) -> None:
        base = entry.index
        if entry.subindex == 0:
            if value > 8:
                raise SdoAbortError(Abort.VALUE_TOO_HIGH)
            bits = 0
            for sub in range(1, value + 1):
                index, subindex, length = parse_mapping(int(self.values[(base, sub)]))
                target = self.od.entry(index, subindex)
                receive = 0x1600 <= base <= 0x1603  # an RPDO writes what it maps: writable objects only
                if (target is None or not target.pdo_mappable or target.bits != length
                        or (receive and not target.writable)):
                    raise SdoAbortError(Abort.NOT_MAPPABLE)
                bits += length
            if bits > 64:
                raise SdoAbortError(Abort.PDO_TOO_LONG)
        elif int(self.values[(base, 0)]) != 0:
            raise SdoAbortError(Abort.DEVICE_STATE)  # CiA 301: sub 0 must be 0 while the mapping changes

    def _on_controlword(self, controlword: int) -> None:
        previous, self._previous_controlword = self._previous_controlword, controlword
        option = int(self.values[(0x605A, 0)])
        nxt = cia402.transition(self.state, controlword, previous, quick_stop_to_disabled=option <= 4)
        if nxt == State.QUICK_STOP_ACTIVE and self.state == State.OPERATION_ENABLED and option == 0:
            nxt = State.SWITCH_ON_DISABLED  # option 0: disable the drive function at once
        if nxt != self.state:
            self._enter(nxt)
        if (self.state == State.OPERATION_ENABLED and controlword & cia402.NEW_SET_POINT
                and not previous & cia402.NEW_SET_POINT):
            self._pp_target = self._clamped(int(self.values[(0x607A, 0)]))
            self._apply_targets()

    def _enter(self, state: State) -> None:
        leaving_fault = self.state == State.FAULT and state == State.SWITCH_ON_DISABLED  # a fault reset
        self.state = state
        backend = self.backend
        if leaving_fault:
            self._leave_fault()
        if state == State.OPERATION_ENABLED:
            self._apply_mode()
            backend.set_torque(True)
        elif state in (State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE):
            backend.set_mode(ActuatorMode.VELOCITY)
            decel = int(self.values[(0x6085, 0)]) / self.config.counts_per_radian
            backend.set_profile(decel, 0.0)
            backend.set_goal_velocity(0.0)
        else:
            backend.set_torque(False)
        self._update_statusword()

    def _apply_mode(self) -> None:
        if self.state != State.OPERATION_ENABLED:
            return
        mode = int(self.values[(0x6060, 0)])
        backend = self.backend
        if mode in (Mode.PROFILE_VELOCITY, Mode.CYCLIC_SYNCHRONOUS_VELOCITY):
            backend.set_mode(ActuatorMode.VELOCITY)
        else:
            backend.set_mode(ActuatorMode.EXTENDED_POSITION)
            self._pp_target = None
            backend.set_goal_position(backend.present_position)
        self._apply_targets()

    def _clamped(self, counts: int) -> int:
        low, high = int(self.values[(0x607D, 1)]), int(self.values[(0x607D, 2)])
        return max(low, min(high, counts)) if low < high else counts

    def _apply_targets(self) -> None:
        if self.state != State.OPERATION_ENABLED:
            return
        cfg, backend = self.config, self.backend
        scale = cfg.direction / cfg.counts_per_radian
        mode = int(self.values[(0x6060, 0)])
        if mode == Mode.CYCLIC_SYNCHRONOUS_VELOCITY:
            backend.set_profile(0.0, 0.0)
            backend.set_goal_velocity(int(self.values[(0x60FF, 0)]) * scale)
        elif mode == Mode.PROFILE_VELOCITY:
            backend.set_profile(int(self.values[(0x6083, 0)]) / cfg.counts_per_radian, 0.0)
            backend.set_goal_velocity(int(self.values[(0x60FF, 0)]) * scale)
        elif mode == Mode.CYCLIC_SYNCHRONOUS_POSITION:
            backend.set_profile(0.0, 0.0)
            target = self._clamped(int(self.values[(0x607A, 0)]))
            backend.set_goal_position((target - cfg.zero) * scale)
        elif mode == Mode.PROFILE_POSITION and self._pp_target is not None:
            speed = int(self.values[(0x6081, 0)]) / cfg.counts_per_radian
            backend.set_profile(0.0, speed)
            backend.set_goal_position((self._pp_target - cfg.zero) * scale)

    # --- actual values and the drive's own transitions ------------------------------------------
    def _refresh(self, entry: Entry | None = None) -> None:
        """Actual values from the backend (all of them, or just the one about to be read)."""
        index = None if entry is None else entry.index
        cfg, backend = self.config, self.backend
        if index in (None, 0x6064):
            position = backend.present_position
            self.values[(0x6064, 0)] = _i32(cfg.zero + cfg.direction * round(position * cfg.counts_per_radian))
        if index in (None, 0x606C):
            velocity = backend.present_velocity
            self.values[(0x606C, 0)] = _i32(cfg.direction * round(velocity * cfg.counts_per_radian))
        if index in (None, 0x6077):
            rated = int(self.values[(0x6076, 0)]) / 1000.0
            torque = backend.present_torque if self.state == State.OPERATION_ENABLED else 0.0
            per_mille = round(cfg.direction * torque / rated * 1000) if rated > 0 else 0
            self.values[(0x6077, 0)] = max(-32768, min(32767, per_mille))
        if index in (None, 0x6041):
            self._progress()

    def _progress(self) -> None:
        """The drive's own transitions: a quick stop or fault reaction that has come to rest."""
        if self.state in (State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE):
            moving = abs(self.backend.present_velocity) * self.config.counts_per_radian > AT_REST
            if not moving:
                if self.state == State.FAULT_REACTION_ACTIVE:
                    self._enter(State.FAULT)
                elif int(self.values[(0x605A, 0)]) <= 4:
                    self._enter(State.SWITCH_ON_DISABLED)
        self._update_statusword()

    def _update_statusword(self) -> None:
        word = cia402.STATUSWORD[self.state] | cia402.REMOTE
        if self.state not in (State.NOT_READY_TO_SWITCH_ON, State.SWITCH_ON_DISABLED):
            word |= cia402.VOLTAGE_ENABLED
        if self.state == State.OPERATION_ENABLED and int(self.values[(0x6060, 0)]) == Mode.PROFILE_POSITION:
            target = self._pp_target
            if target is None:
                word |= cia402.TARGET_REACHED
            else:
                cfg = self.config
                actual = cfg.zero + cfg.direction * round(self.backend.present_position * cfg.counts_per_radian)
                speed = abs(self.backend.present_velocity) * cfg.counts_per_radian
                if abs(actual - target) <= TARGET_WINDOW and speed <= AT_REST:
                    word |= cia402.TARGET_REACHED
        self.values[(0x6041, 0)] = word

    # --- faults ---------------------------------------------------------------------------------
    def raise_fault(self, error_code: int = GENERIC_ERROR, register: int = 0x01) -> None:
        """A drive fault: EMCY, fault reaction (a stop), then fault until a fault reset."""
        self.values[(0x603F, 0)] = error_code
        self.values[(0x1001, 0)] = register
        self._emcy(error_code, register)
        if self.state not in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            self._enter(State.FAULT_REACTION_ACTIVE)
            self._progress()

    def report(self, error_code: int, register: int = 0x11) -> None:
        """An EMCY that is no fault of the drive's own (e.g. 0x8140, recovered from bus-off; the
        error register's communication bit): the state machine is left as it is."""
        self._emcy(error_code, register)

    def _emcy(self, error_code: int, register: int) -> None:
        cob = int(self.values[(0x1014, 0)])
        if cob & COB_INVALID:
            return
        self._emit(cob & 0x7FF, struct.pack("<HB", error_code, register) + b"\0" * 5)

    def _leave_fault(self) -> None:
        self.values[(0x603F, 0)] = 0
        self.values[(0x1001, 0)] = 0
        self._emcy(0x0000, 0)


def _i32(value: int) -> int:
    return max(-(1 << 31), min((1 << 31) - 1, value))
