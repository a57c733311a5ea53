"""An emulated Dynamixel's register image: reads, writes with their rules (access, EEPROM lock,
range, limits), the write plans per span, and Indirect Address / Indirect Data."""

from __future__ import annotations

from snake_hil.emulator.dynamixel.codes import ACCESS_ERROR, DATA_LENGTH, DATA_LIMIT, DATA_RANGE, WriteError
from snake_hil.emulator.dynamixel.state import DeviceState
from snake_hil.wire.dynamixel.control_table import Register


class RegisterImage(DeviceState):
    """The control table as the host reads and writes it (a part of :class:`DynamixelDevice`)."""

    def read(self, address: int, length: int) -> tuple[int, bytes]:
        """(error, data) of a READ; past the end of the table: Access Error and no data. An
        Indirect Data byte reads as the byte its Indirect Address points at."""
        if length <= 0 or address < 0 or address + length > self.spec.size:
            return self._error(ACCESS_ERROR), b""
        self.refresh(address, length)
        if not self._touches_indirect(address, length):
            return 0, bytes(self.memory.data[address : address + length])
        data = bytearray(self.memory.data[address : address + length])
        for offset, target in self._indirect_targets(address, length):
            self.refresh(target, 1)
            data[offset] = self.memory.data[target]
        return 0, bytes(data)

    def _touches_indirect(self, address: int, length: int) -> bool:
        """Whether a span includes Indirect Data bytes (worked out once per span: the control loop's
        reads and writes are a few spans, asked every tick)."""
        known = self._indirect_spans.get((address, length))
        if known is None:
            known = self.spec.indirect_span(address, length)
            if len(self._indirect_spans) < 256:
                self._indirect_spans[(address, length)] = known
        return known

    def _indirect_targets(self, address: int, length: int) -> list[tuple[int, int]]:
        """(offset in the span, target address) of every Indirect Data byte in [address, address + length)."""
        pointers = self.spec.indirect_data
        memory = self.memory.data
        return [(offset, int.from_bytes(memory[pointers[address + offset] : pointers[address + offset] + 2], "little"))
                for offset in range(length) if address + offset in pointers]

    def _registers_in(self, address: int, data: bytes) -> list[tuple[Register, int]]:
        """Whole registers covered by a write and their new values, or raise WriteError."""
        plan = self._write_plans.get((address, len(data)))
        if plan is None:
            plan = self._write_plan(address, len(data))
        if isinstance(plan, int):
            raise WriteError(plan)
        covered = [(reg, int.from_bytes(data[start:stop], "little", signed=reg.signed)) for reg, start, stop in plan]
        for reg, value in covered:
            if not reg.writable:
                raise WriteError(ACCESS_ERROR)
            if reg.eeprom and self.spec.eeprom_locked_by_torque and self.torque_on and reg.name != "Torque Enable":
                raise WriteError(ACCESS_ERROR)
            if not reg.minimum <= value <= reg.maximum:
                raise WriteError(DATA_RANGE)
            self._check_limit(reg, value)
        return covered

    def _write_plan(self, address: int, length: int) -> tuple[tuple[Register, int, int], ...] | int:
        """Which whole registers a write of ``length`` bytes at ``address`` covers -- (register, first
        and end offset in the data) -- or the error number if the span itself is refused. Depends on
        the span alone, so it is worked out once per span."""
        end = address + length
        plan: tuple[tuple[Register, int, int], ...] | int
        if not length or address < 0 or end > self.spec.size:
            plan = ACCESS_ERROR
        else:
            covered: list[tuple[Register, int, int]] = []
            position = address
            while position < end:
                reg = self.spec.at(position)
                if reg is None or not reg.writable:
                    covered, plan = [], ACCESS_ERROR
                    break
                if reg.address != position or reg.end > end:
                    covered, plan = [], DATA_LENGTH
                    break
                covered.append((reg, position - address, reg.end - address))
                position = reg.end
            else:
                plan = tuple(covered)
        if len(self._write_plans) < 256:  # any span a host may send; the usual ones are few
            self._write_plans[(address, length)] = plan
        return plan

    def _check_limit(self, reg: Register, value: int) -> None:
        m = self.memory
        goals = ("Goal Velocity", "Goal Position", "Moving Speed", "Goal Current", "Goal PWM")
        if self.watchdog_expired and reg.name in goals:
            raise WriteError(DATA_RANGE)
        if self._p2:
            if reg.name == "Goal Velocity" and abs(value) > m.get("Velocity Limit"):
                raise WriteError(DATA_LIMIT)
            if reg.name == "Goal Current" and abs(value) > m.get("Current Limit"):
                raise WriteError(DATA_LIMIT)
            if reg.name == "Goal PWM" and abs(value) > m.get("PWM Limit"):
                raise WriteError(DATA_LIMIT)
            if reg.name == "Operating Mode" and value not in self.spec.operating_modes:
                raise WriteError(DATA_RANGE)
            if reg.name == "Goal Position" and m.get("Operating Mode") == 3 and not (
                m.get("Min Position Limit") <= value <= m.get("Max Position Limit")
            ):
                raise WriteError(DATA_LIMIT)
            if reg.name == "Bus Watchdog" and value == 0:
                self._clear_watchdog()
        elif reg.name == "Goal Position" and self._p1_joint_mode() and not (
            m.get("CW Angle Limit") <= value <= m.get("CCW Angle Limit")
        ):
            raise WriteError(DATA_LIMIT)  # -> the 1.0 Angle Limit error bit

    def write(self, address: int, data: bytes) -> int:
        """Apply a WRITE; returns the error (0 on success)."""
        goal = self._goal_writes.get((address, len(data)))
        if goal is not None:
            return goal(data)
        if self._touches_indirect(address, len(data)):
            return self._write_indirect(address, data)
        try:
            covered = self._registers_in(address, data)
        except WriteError as err:
            return self._error(err.code)
        memory = self.memory
        for reg, value in covered:
            if reg.name == "Bus Watchdog" and self._p2:
                self._clear_watchdog()
            memory.set(reg.name, value)
        for reg, _ in covered:
            self._apply(reg.name)
        return 0

    def _write_indirect(self, address: int, data: bytes) -> int:
        """A WRITE that includes Indirect Data bytes (see :meth:`_indirect_plan`); 0 or the error."""
        try:
            covered, plain = self._indirect_plan(address, data)
        except WriteError as err:
            return self._error(err.code)
        memory = self.memory
        for where, value in plain:
            memory.data[where] = value
        for reg, value in covered:
            memory.set(reg.name, value)
        for reg, _ in covered:
            self._apply(reg.name)
        return 0

    def _indirect_plan(self, address: int,
                       data: bytes) -> tuple[list[tuple[Register, int]], list[tuple[int, int]]]:
        """What a write that includes Indirect Data bytes does -- (registers and values, plain bytes) --
        or raise WriteError; nothing is written. Each Indirect Data byte goes to the byte its Indirect
        Address points at, and the bytes so written must make whole registers there, which obey
        their own rules (access, EEPROM lock, range, limits): as the e-Manual says, the Indirect Data
        "inherits" the target's properties. A target that is itself an Indirect Data byte (each
        points at itself until mapped) is a plain byte, stored and read as it is. The write's other
        bytes must be whole registers too; one that rewrites an Indirect Address, or a byte also
        written through Indirect Data, in the same packet is refused (Access Error): which would
        win is not documented."""
        targets = dict(self._indirect_targets(address, len(data)))
        pointers = set(self.spec.indirect_data.values())
        writes: dict[int, int] = {}  # target address -> byte
        plain: list[tuple[int, int]] = []  # Indirect Data bytes as targets: stored as they are
        direct: list[tuple[int, int]] = []  # (address, byte) of the write's own, non-indirect bytes
        for offset, value in enumerate(data):
            if offset in targets:
                target = targets[offset]
                if target in writes or any(t == target for t, _ in plain):
                    raise WriteError(ACCESS_ERROR)  # two Indirect Data bytes on one target
                if target in self.spec.indirect_data:
                    plain.append((target, value))
                else:
                    writes[target] = value
            else:
                where = address + offset
                if any(p <= where < p + 2 for p in pointers) or where in writes:
                    raise WriteError(ACCESS_ERROR)
                direct.append((where, value))
        if any(where in writes for where, _ in direct):
            raise WriteError(ACCESS_ERROR)
        runs: list[tuple[int, bytes]] = []
        for pairs in (sorted(writes.items()), direct):  # consecutive addresses make one run
            start: int | None = None
            chunk = bytearray()
            for where, value in pairs:
                if start is not None and where == start + len(chunk):
                    chunk.append(value)
                    continue
                if start is not None:
                    runs.append((start, bytes(chunk)))
                start, chunk = where, bytearray([value])
            if start is not None:
                runs.append((start, bytes(chunk)))
        covered: list[tuple[Register, int]] = []
        for run_start, run in runs:
            covered += self._registers_in(run_start, run)
        return covered, plain

    def _write_goal_position(self, data: bytes) -> int:
        """:meth:`write` of Goal Position alone (2.0): the same checks, in the same order."""
        reg, m = self._goal_position, self.memory
        value = int.from_bytes(data, "little", signed=True)
        if not reg.minimum <= value <= reg.maximum or self.watchdog_expired:
            return DATA_RANGE
        if m.data[self._mode_at] == 3 and not m.get("Min Position Limit") <= value <= m.get("Max Position Limit"):
            return DATA_LIMIT
        m.data[reg.address : reg.address + 4] = data
        cfg = self.config
        raw = value + self._turn_offset
        self.backend.set_goal_position(cfg.direction * (raw - cfg.zero_offset) * self._position_unit)
        return 0

    def _write_goal_velocity(self, data: bytes) -> int:
        """:meth:`write` of Goal Velocity alone (2.0): the same checks, in the same order."""
        reg, m = self._goal_velocity, self.memory
        value = int.from_bytes(data, "little", signed=True)
        if not reg.minimum <= value <= reg.maximum or self.watchdog_expired:
            return DATA_RANGE
        if abs(value) > m.get("Velocity Limit"):
            return DATA_LIMIT
        m.data[reg.address : reg.address + 4] = data
        self.backend.set_goal_velocity(self.config.direction * value * self._velocity_unit)
        return 0
