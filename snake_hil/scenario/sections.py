"""The sections of a scenario file, as validated dataclasses (pure data, no I/O).

Every layer reads its configuration from here -- the controller its gains, the plant its engine
settings, the robot I/O its limits -- so this module imports nothing but the validation helpers:
loading a scenario pulls in no controller, emulator or physics code. A dataclass checks its own
fields in ``__post_init__`` and raises :class:`~snake_hil.config.ConfigError`; the scenario loader
adds the file and the section to the message. Checks that need several sections (modes of the
robot, sizes of the run) are the loader's.
"""

from __future__ import annotations

import ipaddress
import math
from dataclasses import dataclass, field, fields, replace

from snake_hil.config import ConfigError, require_at_most, require_choice, require_positive, require_within
from snake_hil.reference.paths import MIN_POINT_DISTANCE

#: paper's epsilon (Table I)
PAPER_EPSILON = math.pi / 200

# Plausibility bounds on values that are otherwise absurd (typos, unit slips): see the fields.
#: head speed along the path [m/s]
MAX_SPEED = 1.0
#: serpenoid spatial frequency T [1/m] (a 1 cm wavelength)
MAX_PERIOD = 100.0
#: any coordinate of the path [m]
MAX_COORDINATE = 1000.0
#: PyBullet solver iterations per step (the default is 50)
MAX_SOLVER_ITERATIONS = 1000


@dataclass(frozen=True)
class ReferenceConfig:
    """The desired head path and how the head moves along it.

    Plausibility bounds: speed <= 1 m/s, |alpha| <= pi, period <= 100 1/m, |nu0| <= 2 pi, every
    coordinate (x0, y0, points) within +/- 1000 m.
    """

    #: "serpenoid" (paper eqs. (12)-(15)), "points" (any planar path through ``points``) or "live"
    #: (targets arrive while running from ``live_source``; the body starts on the serpenoid of
    #: alpha, period, x0, y0, nu0 behind its start point, as in every run)
    path: str = "serpenoid"
    #: head speed along the path [m/s], in (0, 1] (paper: s = 0.0075 t)
    speed: float = 0.0075
    #: serpenoid winding angle alpha [rad], in [-pi, pi]
    alpha: float = 1.0
    #: serpenoid "period" T [1/m], in (0, 100]
    period: float = 1.5
    #: serpenoid start point, x [m], in [-1000, 1000]
    x0: float = 0.0
    #: serpenoid start point, y [m], in [-1000, 1000]
    y0: float = 0.0
    #: serpenoid initial tangent angle [rad], in [-2 pi, 2 pi]; unset means nu(0) = alpha
    nu0: float | None = None
    #: path = "points": the path as [[x, y], ...] [m], coordinates in [-1000, 1000], consecutive
    #: points distinct
    points: tuple[tuple[float, float], ...] | None = None
    #: path = "points": head arc length at t = 0 [m]; unset means the least that fits the body
    head_start: float | None = None
    #: look-up table step [s]; unset means one row per control period
    table_dt: float | None = None
    #: compute the reference each tick from the path (no look-up table); a serpenoid or points path
    #: is then announced in full at t = 0 and gives the table's run. path = "live" is always online
    online: bool = False
    #: path = "live": "udp" (JSON lines on live_listen), "natnet" (a second rigid body of the mocap
    #: stream: a pointer), "keyboard" (snake-hil drive, or scripted keys) or "script" (only the
    #: targets of a Python session's ``steer``)
    live_source: str = "udp"
    #: path = "live", udp: where to listen, "host:port" (an IP address; loopback by default; port 0:
    #: any free port)
    live_listen: str = "127.0.0.1:1520"
    #: path = "live", udp: listen beyond loopback (anyone on that network could send targets: give
    #: live_allow); without it a live_listen beyond loopback is refused
    live_listen_beyond_loopback: bool = False
    #: path = "live", udp: the senders whose targets are taken, IP addresses or networks ("10.0.0.0/24");
    #: unset: only the loopback address it listens on. Others are refused, counted and logged
    live_allow: tuple[str, ...] | None = None
    #: path = "live": an unstamped target is where the head should be this long after it arrives [s]
    live_delay: float = 1.0
    #: path = "live": silence this long once the head has reached the last target is a fault [s]
    live_timeout: float = 1.0
    #: path = "live": targets further apart than this speed allows are jumps, refused [m/s]
    live_max_speed: float = 0.5
    #: path = "live": least distance between path nodes [m]
    live_spacing: float = 0.01
    #: path = "live", natnet: the pointer's rigid-body ID in the mocap stream (the head's is 1)
    live_rigid_body: int = 2
    #: path = "live", natnet: the mocap emulator moves the pointer along these points [[x, y], ...] [m]
    #: (ignored on the wire, where the operator moves a real one)
    live_pointer_points: tuple[tuple[float, ...], ...] | None = None
    #: path = "live", natnet: the emulated pointer's speed along them [m/s]
    live_pointer_speed: float = 0.0075
    #: path = "live", keyboard: the curvature of the target's path while left / right is held [1/m]
    #: (its heading turns at this times its speed; the serpenoid's mean |curvature| is 6 1/m)
    live_turn_curvature: float = 4.0

    def __post_init__(self) -> None:
        require_choice(self, "path", ("serpenoid", "points", "live"))
        require_choice(self, "live_source", LIVE_SOURCES)
        require_positive(self, "live_delay", "live_timeout", "live_max_speed", "live_spacing", "live_turn_curvature",
                         "live_pointer_speed")
        require_at_most(self, MAX_SPEED, "m/s", "live_pointer_speed", "live_max_speed")
        if not 2 <= self.live_rigid_body <= 2**31 - 1:
            raise ConfigError("live_rigid_body", self.live_rigid_body,
                              "must be a rigid-body ID >= 2 (1 is the head's)")
        pointer = self.live_pointer_points
        if pointer is not None:
            if self.live_source != "natnet":
                raise ConfigError("live_pointer_points", pointer, 'only used with live_source = "natnet"')
            if len(pointer) < 3:
                raise ConfigError("live_pointer_points", pointer, "the pointer's path needs at least 3 points")
            _check_points(pointer, "live_pointer_points")
        if self.path == "live":
            _check_listen(self.live_listen, self.live_listen_beyond_loopback, self.live_allow)
            if self.live_source == "keyboard" and self.speed > 0.9 * self.live_max_speed:
                raise ConfigError("speed", self.speed, f"the keyboard's target starts at speed; it must be <= 0.9 "
                                  f"live_max_speed = {0.9 * self.live_max_speed:g} m/s (faster targets are jumps)")
            if self.live_source == "natnet" and self.live_pointer_speed > 0.9 * self.live_max_speed:
                raise ConfigError("live_pointer_speed", self.live_pointer_speed,
                                  f"must be <= 0.9 live_max_speed = {0.9 * self.live_max_speed:g} m/s (faster targets "
                                  "are jumps)")
            if self.online:
                raise ConfigError("online", self.online, 'path = "live" is always online; leave online out')
            if self.table_dt is not None:
                raise ConfigError("table_dt", self.table_dt, 'not used with path = "live" (no table)')
        else:
            for name in LIVE_KEYS:
                if getattr(self, name) != _REFERENCE_DEFAULTS[name]:
                    raise ConfigError(name, getattr(self, name), 'only used with path = "live"')
        require_positive(self, "speed", "period")
        require_at_most(self, MAX_SPEED, "m/s", "speed")
        require_at_most(self, MAX_PERIOD, "1/m", "period")
        require_within(self, -math.pi, math.pi, "[-pi, pi]", "alpha")
        require_within(self, -2 * math.pi, 2 * math.pi, "[-2 pi, 2 pi]", "nu0")
        require_within(self, -MAX_COORDINATE, MAX_COORDINATE, f"[-{MAX_COORDINATE:g}, {MAX_COORDINATE:g}] m",
                       "x0", "y0")
        if self.table_dt is not None:
            require_positive(self, "table_dt")
        if self.path == "points":
            if self.points is None or len(self.points) < 3:
                raise ConfigError("points", self.points, 'path = "points" needs at least 3 points [[x, y], ...]')
            _check_points(self.points)
            if self.head_start is not None and self.head_start < 0:
                raise ConfigError("head_start", self.head_start, "must be >= 0")
        elif self.points is not None or self.head_start is not None:
            key = "points" if self.points is not None else "head_start"
            raise ConfigError(key, getattr(self, key), 'only used with path = "points"')


#: where a live head path may come from
LIVE_SOURCES = ("udp", "natnet", "keyboard", "script")
#: the keys only path = "live" uses
LIVE_KEYS = ("live_source", "live_listen", "live_listen_beyond_loopback", "live_allow", "live_delay", "live_timeout",
             "live_max_speed", "live_spacing",
             "live_rigid_body", "live_pointer_points", "live_pointer_speed", "live_turn_curvature")


def _check_listen(listen: str, beyond_loopback: bool, allow: tuple[str, ...] | None) -> None:
    """live_listen is an IPv4 address and port; beyond loopback only when named, and then with the
    senders it takes named too; every live_allow entry an address or a network."""
    host, _, port = listen.rpartition(":")
    if not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ConfigError("live_listen", listen, 'must be "host:port" with a port 0..65535 (e.g. "127.0.0.1:1520")')
    try:
        address = ipaddress.IPv4Address(host)
    except ValueError:
        raise ConfigError("live_listen", listen, 'the host must be an IPv4 address (e.g. "127.0.0.1:1520")') from None
    if not address.is_loopback and not beyond_loopback:
        raise ConfigError("live_listen", listen, "listens beyond loopback, where anyone on the network could steer "
                          "the robot: set live_listen_beyond_loopback = true and name the senders in live_allow")
    if address.is_loopback and beyond_loopback:
        raise ConfigError("live_listen_beyond_loopback", True, f"live_listen = {listen!r} is a loopback address")
    if allow is None:
        if not address.is_loopback:
            raise ConfigError("live_allow", None, "must name the senders whose targets are taken when listening "
                              'beyond loopback (e.g. ["192.168.1.20"] or ["192.168.1.0/24"])')
        return
    if not allow:
        raise ConfigError("live_allow", [], "names no sender: every target would be refused")
    for k, entry in enumerate(allow):
        try:
            ipaddress.ip_network(entry, strict=False)
        except (ValueError, TypeError):
            raise ConfigError(f"live_allow[{k}]", entry, 'must be an IP address or network ("10.0.0.5", '
                              '"10.0.0.0/24")') from None


def _check_points(points: tuple[tuple[float, ...], ...], key: str = "points") -> None:
    """Every point is [x, y] within the coordinate bound, and no point repeats the one before."""
    for i, point in enumerate(points):
        if len(point) != 2:
            raise ConfigError(f"{key}[{i}]", list(point), "every point must be [x, y]")
        if not all(-MAX_COORDINATE <= c <= MAX_COORDINATE for c in point):
            raise ConfigError(f"{key}[{i}]", list(point),
                              f"coordinates must be in [-{MAX_COORDINATE:g}, {MAX_COORDINATE:g}] m")
        if i and math.dist(point, points[i - 1]) <= MIN_POINT_DISTANCE:
            raise ConfigError(f"{key}[{i}]", list(point), f"repeats {key}[{i - 1}]; consecutive points must differ")


@dataclass(frozen=True)
class RunConfig:
    """How long and how fast a run goes."""

    #: simulated duration [s]: finite, > 0 (and at most MAX_TICKS control ticks, checked by the scenario)
    duration: float = 100.0
    #: control loop rate [Hz]
    control_rate: float = 50.0
    #: how yaw joints receive u on a plant: "position" (u integrated into Goal Position, 0.088 deg
    #: resolution; the default: lower head and joint errors in lockstep and direct runs) or
    #: "velocity" (Goal Velocity, quantised to 0.229 rpm, comparable to the gait's joint rates)
    yaw_command: str = "position"
    #: every random choice of a run -- physics parameters, noise, the start pose, random faults --
    #: derives from this (same seed and scenario: the same lockstep run, bit for bit)
    seed: int = 0

    def __post_init__(self) -> None:
        require_positive(self, "duration", "control_rate")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed < 2**63:
            raise ConfigError("seed", self.seed, "must be an integer 0 .. 2^63 - 1")
        if not math.isfinite(self.duration):
            raise ConfigError("duration", self.duration, "must be a finite number > 0")
        require_choice(self, "yaw_command", ("velocity", "position"))
        if self.control_rate > 2000:
            raise ConfigError("control_rate", self.control_rate, "must be <= 2000 Hz")

    @property
    def control_period(self) -> float:
        return 1.0 / self.control_rate

    @property
    def ticks(self) -> int:
        """Control ticks in the run (t = 0 .. duration inclusive of t = 0, exclusive of the end)."""
        return math.ceil(self.duration * self.control_rate - 1e-9)


#: when a mode decision is computed (ControllerConfig.decision)
DECISION_TIMINGS = ("auto", "at_switch", "ahead")
#: how a switch changes the contacts (``[controller] transition``)
TRANSITIONS = ("instant", "make_before_break")


#: mode selections ([controller] selection) and the physical selection's conditions
SELECTIONS = ("paper", "physical")
PHYSICAL_CONDITION_NAMES = ("load", "friction", "lift", "lifted_slip")
#: the lifted-wheel slip limit of the physical selection when max_lifted_slip is not set [m/s]
DEFAULT_MAX_LIFTED_SLIP = 0.03


@dataclass(frozen=True)
class ControllerConfig:
    """Gains and switching settings (paper defaults: K = 2, K_r = 1, Delta T = 2 s)."""

    #: 1 = fixed mode (the paper's Case 1 uses mode 1), 2 = proposed switching
    case: int = 2
    #: head feedback gain K of eq. (3) [1/s] (scenario key ``K``)
    k: float = field(default=2.0, metadata={"key": "K"})
    #: redundancy gain K_r of eq. (6) [1/s] (scenario key ``K_r``)
    k_r: float = field(default=1.0, metadata={"key": "K_r"})
    #: switching period Delta T [s]; also the prediction horizon
    switch_period: float = 2.0
    #: RK4 step of the mode prediction [s]; conditions (8), (9) are checked every half step
    prediction_dt: float = 0.4
    #: singularity threshold c_s of condition (9) on k = det(A^T A)
    c_s: float = 1e-3
    #: exclude modes with three or more consecutive wheel-less links (paper's n = 8 case)
    lift_limit: bool = False
    #: mode used throughout in case 1
    fixed_mode: int = 1
    #: mode before the first switching time (c(t_-1) of condition (7))
    initial_mode: int = 1
    #: extension (not in the paper): condition (8) also requires every grounded wheel to carry at
    #: least this share of the weight on equally stiff tyres, so that no grounded link rests
    #: unloaded; unset keeps the paper's conditions
    min_wheel_load: float | None = None
    #: extension (not in the paper, issue 14): a mode is admissible only if, at every prediction
    #: node before the last, the wheels it lifts would slide sideways slower than this [m/s] were
    #: they to touch the floor (|a_r v - b_r u| on its lifted rows r): a lifted link that fails to
    #: lift then does not fight the grounded ones; unset keeps the paper's conditions
    max_lifted_slip: float | None = None
    #: "paper": eq. (11) with conditions (7)-(9) only; "physical" (issue 14): also the physical
    #: conditions named in ``physical_conditions`` (see ``snake_hil.control.physical_selection``)
    selection: str = "paper"
    #: which physical conditions are on (physical selection only): any of load, friction, lift,
    #: lifted_slip
    physical_conditions: tuple[str, ...] = PHYSICAL_CONDITION_NAMES
    #: load: the least share of the weight every grounded link must carry on equal tyres
    min_link_load: float = 0.02
    #: friction: the largest quasi-static lateral force of a grounded link, as a share of mu N
    max_friction_use: float = 0.5
    #: friction: rolling resistance coefficient of the wheels (a share of the normal load); unset:
    #: the plant's ([plant] rolling_resistance), so the selection assumes what the plant does
    rolling_resistance: float | None = None
    #: friction: the wheels' lateral friction coefficient mu
    wheel_friction: float = 1.0
    #: lift: RMS of each pitch hinge's error from its set-point [rad], independent between hinges
    #: (Goal Velocity's dead band under the PI law and the measured steady errors: ~0.3 epsilon)
    pitch_tolerance: float = 0.005
    #: lift: least height of a lifted wheel above the grounded wheels' plane at that tolerance [m]
    min_lift_height: float = 0.0
    #: lift: largest static holding torque of a pitch joint, as a share of its stall torque
    max_lift_torque: float = 0.5
    #: lift: the pitch servo's stall torque [N m] (MX-64 at 12 V)
    pitch_stall_torque: float = 6.0
    #: lift: the mass of a link [kg]
    link_mass: float = 0.35
    #: cost term: V + this x (largest predicted friction use) [m]; 0 keeps the paper's cost
    constraint_force_weight: float = 0.0
    #: when the decision for a switching time t_k is computed: "at_switch" -- at t_k from the state
    #: measured then, the loop waiting for it (the paper); "ahead" -- started ``decision_lead``
    #: before t_k in a worker thread, from the state measured then and predicted to t_k by the
    #: model, and applied at t_k (the loop never waits); "auto" -- ahead on the wall clock
    #: (realtime, robot), at_switch on a virtual clock (kinematic, direct, lockstep)
    decision: str = "auto"
    #: how long before t_k an "ahead" decision starts [s], rounded up to whole control periods;
    #: must exceed the decision's compute time and stay below switch_period. "auto": measured
    #: before the clock starts -- 2.5 times the slowest of three decisions of this run's n and
    #: selection, plus two periods, at least 0.1 s -- on the wall clock; 0.2 s on a
    #: virtual clock, where a measured lead would make the run depend on the machine
    decision_lead: float | str = "auto"
    #: how a switch changes the contacts: "instant" -- the new mode in force at t_k, its lifted
    #: links raised while its new links come down (the paper); "make_before_break" (issue 34) --
    #: for ``make_time`` after t_k the union of the old and the new grounded sets is in force
    #: (the joint input keeps every wheel of both, the pitch joints lower the new links), then the
    #: new mode (the old mode's extra links raised); a switch that only raises links is instant
    transition: str = "instant"
    #: make_before_break: how long the union stays in force after t_k [s]; below switch_period / 2
    make_time: float = 0.4

    def __post_init__(self) -> None:
        require_choice(self, "case", (1, 2))
        require_choice(self, "decision", DECISION_TIMINGS)
        require_choice(self, "transition", TRANSITIONS)
        require_positive(self, "make_time")
        if self.transition == "make_before_break" and not self.make_time < self.switch_period / 2:
            raise ConfigError("make_time", self.make_time,
                              f"must be below switch_period / 2 ({self.switch_period / 2:g})")
        if (self.transition == "make_before_break" and not isinstance(self.decision_lead, str)
                and self.decision_lead + self.make_time >= self.switch_period):
            raise ConfigError("decision_lead", self.decision_lead,
                              f"with make_time ({self.make_time:g}) must be shorter than switch_period "
                              f"({self.switch_period:g}): a decision starts after the last transition has ended")
        if isinstance(self.decision_lead, str):
            if self.decision_lead != "auto":
                raise ConfigError("decision_lead", self.decision_lead, 'must be a number of seconds or "auto"')
        else:
            require_positive(self, "decision_lead")
        if not isinstance(self.decision_lead, str) and self.decision_lead >= self.switch_period:
            raise ConfigError("decision_lead", self.decision_lead,
                              f"must be shorter than switch_period ({self.switch_period})")
        require_positive(self, "k", "k_r", "switch_period", "prediction_dt", "c_s")
        if self.prediction_dt > self.switch_period:
            raise ConfigError(
                "prediction_dt", self.prediction_dt, f"must not exceed switch_period ({self.switch_period})"
            )
        if self.max_lifted_slip is not None:
            require_positive(self, "max_lifted_slip")
        require_choice(self, "selection", SELECTIONS)
        if self.selection == "paper":
            for name in PHYSICAL_KEYS:
                if getattr(self, name) != _PHYSICAL_DEFAULTS[name]:
                    raise ConfigError(name, getattr(self, name),
                                      'is a physical condition: it needs selection = "physical"')
        else:
            unknown = [c for c in self.physical_conditions if c not in PHYSICAL_CONDITION_NAMES]
            if unknown or not isinstance(self.physical_conditions, tuple):
                raise ConfigError("physical_conditions", list(self.physical_conditions),
                                  f"must list some of {', '.join(PHYSICAL_CONDITION_NAMES)}")
            require_positive(self, "max_friction_use", "wheel_friction", "pitch_tolerance", "max_lift_torque",
                             "pitch_stall_torque", "link_mass")
            for name in ("rolling_resistance", "constraint_force_weight", "min_lift_height"):
                if getattr(self, name) is not None and getattr(self, name) < 0:
                    raise ConfigError(name, getattr(self, name), "must be >= 0")
            if not 0 <= self.min_link_load < 1:
                raise ConfigError("min_link_load", self.min_link_load, "must be a share of the weight in [0, 1)")
        if self.min_wheel_load is not None and not 0 <= self.min_wheel_load < 1:
            raise ConfigError("min_wheel_load", self.min_wheel_load, "must be a share of the weight in [0, 1)")
        for name in ("fixed_mode", "initial_mode"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(name, value, "must be a mode number >= 1")

    @property
    def effective_max_lifted_slip(self) -> float | None:
        """The lifted-wheel slip limit in force: the key's value, or under the physical selection
        with lifted_slip on and the key unset, ``DEFAULT_MAX_LIFTED_SLIP``."""
        if self.selection == "physical" and "lifted_slip" in self.physical_conditions:
            return DEFAULT_MAX_LIFTED_SLIP if self.max_lifted_slip is None else self.max_lifted_slip
        return self.max_lifted_slip

    def with_plant(self, plant: PhysicsConfig) -> ControllerConfig:
        """This section with what it leaves to the plant filled in: an unset ``rolling_resistance`` is
        ``plant``'s (the one place that rule lives; a selection given no plant assumes the default
        plant's)."""
        if self.rolling_resistance is not None or self.selection != "physical":
            return self
        return replace(self, rolling_resistance=plant.rolling_resistance)

    @property
    def start_mode(self) -> int:
        """The mode in force at t = 0: the fixed mode in Case 1, the initial mode in Case 2."""
        return self.fixed_mode if self.case == 1 else self.initial_mode


PITCH_PATTERNS = ("table1", "geometric")


@dataclass(frozen=True)
class PitchConfig:
    """Gains of the PI law (16) and Table I's epsilon."""

    #: proportional gain k_p of the pitch joints' PI law (16) [1/s]
    k_p: float = 4.0
    #: integral gain k_i of the PI law (16) [1/s^2], >= 0
    k_i: float = 0.1
    #: Table I's epsilon, the pitch angle that lifts or lowers a link [rad] (paper: pi/200)
    epsilon: float = PAPER_EPSILON
    #: "table1" (the paper) or "geometric" (3-D corrected, see module docstring)
    pattern: str = "table1"
    #: geometric pattern: recompute the set-points for the current posture this often [s]
    refresh_period: float = 0.1

    def __post_init__(self) -> None:
        require_positive(self, "k_p", "epsilon", "refresh_period")
        require_choice(self, "pattern", PITCH_PATTERNS)
        if self.k_i < 0:
            raise ConfigError("k_i", self.k_i, "must be >= 0")



@dataclass(frozen=True)
class PhysicsConfig:
    """Engine and contact settings, applied after every reset."""

    #: physics step [s]; runs shorten it so that whole steps fit one control period
    time_step: float = 1.0 / 200.0
    #: PyBullet's constraint solver iterations per step (at most 1000)
    solver_iterations: int = 50
    #: gravitational acceleration [m/s^2]
    gravity: float = 9.81
    #: lateral friction coefficient of the wheels (Bullet multiplies it with the floor's)
    wheel_friction: float = 1.0
    #: lateral friction coefficient of the floor
    floor_friction: float = 1.0
    #: friction coefficient of the links' bodies (where a body touches the floor or an obstacle)
    body_friction: float = 0.5
    #: tyre compliance of the wheel contacts [N/m] (about 0.3-1 mm under the static load);
    #: without it, more than three coplanar wheels share load arbitrarily (statically indeterminate)
    wheel_contact_stiffness: float = 1e4
    #: contact damping [N s/m]; near critical for a link's mass on that stiffness
    wheel_contact_damping: float = 120.0
    #: a wheel carries load when its contact normal force exceeds this [N]
    grounded_force_threshold: float = 0.05
    #: show the PyBullet GUI (needs a display; refused on a headless machine before anything starts)
    gui: bool = False
    # --- what a real robot differs in (docs: explanation/physics, "Fidelity"); [randomize] spreads
    #: rolling resistance of a wheel on the floor: resisting force per normal load (hard rubber on a
    #: smooth floor 0.01-0.03, literature); the physical selection assumes the same value [1]
    rolling_resistance: float = 0.02
    #: Coulomb friction torque of a wheel's bearing (a sealed miniature ball bearing, estimate) [N m]
    bearing_friction: float = 1e-4
    #: spinning resistance of a wheel's contact patch: torque per normal load about the floor's
    #: normal, 2/3 mu a for a patch of radius a = 1.5 mm [m]
    spinning_friction: float = 1e-3
    #: lateral compliance of a tyre (sideways deflection per sideways force; 0 = rigid, no slip) [m/N]
    tyre_lateral_compliance: float = 3e-4
    #: relaxation length of a tyre: how far it rolls to build up its sideways force (of the order of
    #: the contact length to the wheel radius, Pacejka); with the compliance it sets the slip angle
    #: per unit of friction used [m]
    tyre_relaxation_length: float = 0.01
    #: gear backlash of every servo: the output's free play (MX-64 datasheet: 0.33 deg) [rad]
    backlash: float = 0.0058
    #: servo position loop: velocity command per rad of error = Position P Gain / 128 x this
    #: (ROBOTIS does not publish its PID's inner scaling; fit it from a recording) [1/s]
    position_gain_scale: float = 4.0
    #: motion capture: capture to arrival at the controller (OptiTrack at 120 Hz: 5.56 ms camera
    #: latency + 1 ms software) [s]
    mocap_latency: float = 0.0066
    #: motion capture: frame-to-frame variation of that latency (a half-normal sigma) [s]
    mocap_jitter: float = 5e-4
    #: the USB serial adapter's latency timer (FTDI default 16 ms; ROBOTIS recommends 1 ms) [s]
    latency_timer: float = 0.001
    #: every link's mass as a factor of the URDF's 0.35 kg ([randomize] link_mass multiplies it) [1]
    mass_scale: float = 1.0
    #: every link's centre of mass moved along the link from l_g (positive: towards the tail) [m]
    com_offset: float = 0.0

    def __post_init__(self) -> None:
        require_positive(self, "time_step", "solver_iterations", "gravity", "wheel_friction", "floor_friction",
                         "grounded_force_threshold", "wheel_contact_stiffness", "wheel_contact_damping",
                         "position_gain_scale", "mass_scale", "tyre_relaxation_length")
        for name in ("rolling_resistance", "bearing_friction", "spinning_friction", "tyre_lateral_compliance",
                     "backlash", "mocap_latency", "mocap_jitter", "latency_timer"):
            if not getattr(self, name) >= 0:
                raise ConfigError(name, getattr(self, name), "must be >= 0")
        if self.rolling_resistance > 0.5:
            raise ConfigError("rolling_resistance", self.rolling_resistance, "must be <= 0.5 (a force per load)")
        if self.backlash > 0.1:
            raise ConfigError("backlash", self.backlash, "must be <= 0.1 rad")
        for name in ("mocap_latency", "latency_timer"):
            if getattr(self, name) > 0.255:
                raise ConfigError(name, getattr(self, name), "must be <= 0.255 s")
        if self.mocap_jitter > 0.05:
            raise ConfigError("mocap_jitter", self.mocap_jitter, "must be <= 0.05 s")
        if abs(self.com_offset) > 0.05:
            raise ConfigError("com_offset", self.com_offset, "must be within +-0.05 m")
        if not 0.2 <= self.mass_scale <= 5.0:
            raise ConfigError("mass_scale", self.mass_scale, "must be in [0.2, 5]")


#: [plant] keys a real robot differs in: each has a [randomize] spread of the same name
FIDELITY_KEYS = ("rolling_resistance", "bearing_friction", "spinning_friction", "tyre_lateral_compliance",
                 "tyre_relaxation_length", "backlash", "position_gain_scale", "mocap_latency", "mocap_jitter",
                 "latency_timer", "com_offset")
#: of those, the ones whose [randomize] spread is added to the [plant] value (the others multiply it)
ADDITIVE_SPREADS = ("com_offset",)


@dataclass(frozen=True)
class SafetyConfig:
    """The controller's documented reaction to faults (scenario section ``[safety]``).

    - retry: a failed bus read is retried on the next tick; the last good joint state is used.
    - hold: while the mocap is stale or jumps implausibly (noise burst), or the joint state is old,
      the joints are commanded to stop (zero velocity) instead of acting on bad data.
    - degrade: while any fault is being detected, the mode is kept (no switching).
    - safe stop: a fault that lasts longer than ``safe_stop_after`` -- or any servo reporting a
      hardware error -- stops the robot (zero velocity, then torque off) and ends the run.
    """

    #: a fault detected for longer than this stops the robot (zero velocity, torque off) and ends
    #: the run [s]
    safe_stop_after: float = 0.5
    #: the servos' Bus Watchdog [s]: a controller that dies stops the robot this long after
    bus_watchdog: float = 0.1
    #: how often Hardware Error Status is polled [s]
    hardware_poll: float = 0.2
    #: a head pose that moves more than this between two ticks is implausible (noise burst) [m]
    mocap_jump: float = 0.005
    #: the largest speed commanded to any joint, on the wire and on a plant [rad/s] (at most the
    #: MX-64's no-load 6.6 rad/s)
    max_joint_speed: float = 3.0
    #: the largest |phi| of a yaw joint: a command that would push it further is zeroed (written
    #: to Protocol 1.0 servos as their CW/CCW Angle Limits) [rad]
    yaw_limit: float = 1.9
    #: the largest |psi| of a pitch joint, as yaw_limit [rad]
    pitch_limit: float = 0.3
    #: a CANopen drive whose heartbeat says it left NMT Operational (an NMT Stop from another node)
    #: is sent NMT Start again, once a hardware poll, while the fault lasts (false: the bound ends
    #: the run in a safe stop)
    restart_stopped_nodes: bool = True

    def __post_init__(self) -> None:
        for name in ("safe_stop_after", "bus_watchdog", "hardware_poll", "mocap_jump", "max_joint_speed",
                     "yaw_limit", "pitch_limit"):
            if not getattr(self, name) > 0:
                raise ConfigError(name, getattr(self, name), "must be > 0")
        if self.bus_watchdog > 127 * 0.02:
            raise ConfigError("bus_watchdog", self.bus_watchdog, "must be at most 2.54 s (127 x 20 ms)")
        if self.yaw_limit > 3.0:
            raise ConfigError("yaw_limit", self.yaw_limit, "must be <= 3.0 rad (a single turn of the servo)")
        if self.pitch_limit > 1.5:
            raise ConfigError("pitch_limit", self.pitch_limit, "must be <= 1.5 rad")
        if self.max_joint_speed > 6.6:
            raise ConfigError("max_joint_speed", self.max_joint_speed, "must be <= 6.6 rad/s (MX-64 no-load speed)")




def _check_range(obj: object, name: str, low: float, high: float, unit: str) -> None:
    value = getattr(obj, name)
    if len(value) != 2 or not low <= value[0] <= value[1] <= high:
        raise ConfigError(name, list(value), f"must be [min, max] with {low:g} <= min <= max <= {high:g} {unit}")


@dataclass(frozen=True)
class RandomizeConfig:
    """What varies from run to run (``[randomize]``), drawn from ``[run] seed`` in the runs that
    simulate the robot (direct, lockstep, the real-time plant process); the kinematic model and a
    physical robot vary by themselves. Ranges are drawn uniformly, noises are Gaussian sigmas;
    ``enabled = false`` runs the nominal robot (the noises of the emulators still apply)."""

    #: false: the nominal robot every run (the emulators' noises below still apply)
    enabled: bool = True
    #: motion capture: position noise of every frame (Motive's, roughly; a Gaussian sigma) [m]
    mocap_position_noise: float = 5e-5
    #: motion capture: yaw noise of every frame (a Gaussian sigma) [rad]
    mocap_yaw_noise: float = math.radians(0.05)
    #: servo encoders: noise on every Present Position, before the 4096-tick quantisation [rad]
    servo_position_noise: float = 5e-4
    #: the wheels' Coulomb friction coefficient, drawn uniformly (Bullet multiplies it with the floor's)
    wheel_friction: tuple[float, float] = (0.8, 1.2)
    #: the floor's Coulomb friction coefficient, drawn uniformly
    floor_friction: tuple[float, float] = (0.8, 1.2)
    #: every link's mass, as a factor of the nominal 0.35 kg (drawn per link)
    link_mass: tuple[float, float] = (0.95, 1.05)
    #: tyre contact stiffness [N/m]
    tyre_stiffness: tuple[float, float] = (8e3, 1.2e4)
    #: where the robot is put down, off the scenario's start posture: the head's position (a
    #: Gaussian sigma) [m]
    start_position: float = 0.002
    #: ... the head's heading (a Gaussian sigma) [rad]
    start_heading: float = 0.005
    #: ... every yaw joint (a Gaussian sigma) [rad]
    start_joints: float = 0.005
    #: [plant] rolling_resistance, as a factor drawn uniformly
    rolling_resistance: tuple[float, float] = (0.8, 1.2)
    #: [plant] bearing_friction, as a factor drawn uniformly
    bearing_friction: tuple[float, float] = (0.5, 1.5)
    #: [plant] spinning_friction, as a factor drawn uniformly
    spinning_friction: tuple[float, float] = (0.7, 1.3)
    #: [plant] tyre_lateral_compliance, as a factor drawn uniformly
    tyre_lateral_compliance: tuple[float, float] = (0.8, 1.2)
    #: [plant] tyre_relaxation_length, as a factor drawn uniformly
    tyre_relaxation_length: tuple[float, float] = (0.8, 1.2)
    #: [plant] backlash, as a factor drawn uniformly (per run, the same for every servo)
    backlash: tuple[float, float] = (0.7, 1.3)
    #: [plant] position_gain_scale, as a factor drawn uniformly
    position_gain_scale: tuple[float, float] = (0.9, 1.1)
    #: [plant] mocap_latency, as a factor drawn uniformly (a setup's latency hardly varies)
    mocap_latency: tuple[float, float] = (1.0, 1.0)
    #: [plant] mocap_jitter, as a factor drawn uniformly
    mocap_jitter: tuple[float, float] = (1.0, 1.0)
    #: [plant] latency_timer, as a factor drawn uniformly (a setting: not varied by default)
    latency_timer: tuple[float, float] = (1.0, 1.0)
    #: [plant] com_offset, plus an offset drawn uniformly [m]
    com_offset: tuple[float, float] = (-0.002, 0.002)

    def __post_init__(self) -> None:
        for name in ("mocap_position_noise", "mocap_yaw_noise", "servo_position_noise", "start_position",
                     "start_heading", "start_joints"):
            value = getattr(self, name)
            if not 0 <= value <= 0.1:
                raise ConfigError(name, value, "must be a sigma in [0, 0.1]")
        _check_range(self, "wheel_friction", 0.05, 5.0, "")
        _check_range(self, "floor_friction", 0.05, 5.0, "")
        _check_range(self, "link_mass", 0.5, 2.0, "(factor)")
        _check_range(self, "tyre_stiffness", 1e3, 1e6, "N/m")
        for name in FIDELITY_KEYS:
            if name in ADDITIVE_SPREADS:
                _check_range(self, name, -0.01, 0.01, "m")
            else:
                _check_range(self, name, 0.0, 10.0, "(factor)")


#: [controller] keys that only the physical selection reads, and their defaults
PHYSICAL_KEYS = ("physical_conditions", "min_link_load", "max_friction_use", "rolling_resistance", "wheel_friction",
                 "pitch_tolerance", "min_lift_height", "max_lift_torque", "pitch_stall_torque", "link_mass",
                 "constraint_force_weight")
_PHYSICAL_DEFAULTS = {f.name: f.default for f in fields(ControllerConfig) if f.name in PHYSICAL_KEYS}


_REFERENCE_DEFAULTS = {f.name: f.default for f in fields(ReferenceConfig)}
