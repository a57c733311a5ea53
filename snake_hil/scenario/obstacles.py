"""The ``[[obstacles]]`` of a scenario and the solid shapes they stand for. Pure data and geometry.

::

    [[obstacles]]
    kind = "box"            # a box standing on the floor
    at = [0.3, 0.1]         # centre on the floor [m]
    size = [0.1, 0.05, 0.1] # length (along yaw), width, height [m]
    yaw = 0.0               # [rad]

    [[obstacles]]
    kind = "cylinder"       # an upright cylinder (a peg)
    at = [0.5, -0.1]
    radius = 0.02
    height = 0.1

    [[obstacles]]
    kind = "corridor"       # two walls at +/- width / 2 from a centre line
    follow_reference = true # the centre line is the reference path (or give points = [[x, y], ...])
    width = 0.25            # clear width between the walls' faces [m]
    wall_height = 0.1
    wall_thickness = 0.02

A corridor's centre line is smoothed (the same natural spline as a points path) and its walls are
built from short straight boxes along the two offset curves. Where the centre line bends tighter
than the half width (the inside of a tight turn), the raw offset curve would loop back into the
corridor; wall pieces closer to the centre line than half the width are left out, so the faces
of the walls are everywhere at least ``width / 2`` from the centre line.

The controller never sees obstacles: the paper's controller only tracks its path. They exist in
the plant (PyBullet) and on the figures.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from snake_hil.config import ConfigError, require_choice, require_positive
from snake_hil.model.geometry import FloatArray
from snake_hil.reference.paths import ArcLengthPath, PlacementError, path_from_points

OBSTACLE_KINDS = ("box", "cylinder", "corridor")
#: plausibility bounds: obstacle sizes [m] and coordinates [m]
MAX_OBSTACLE_SIZE = 100.0
MAX_OBSTACLE_COORDINATE = 1000.0
#: length of the straight wall pieces a corridor is built of [m] (sagitta < 0.2 mm at the serpenoid's
#: tightest turn of the inner wall)
WALL_PIECE_LENGTH = 0.01
#: how far a corridor that follows the reference reaches behind the tail at t = 0 and ahead of the
#: head at the end of the run [m]
CORRIDOR_MARGIN = 0.15
#: how far a corridor wall's face may come inside width / 2 of the centre line [m]
FACE_TOLERANCE = 5e-4
#: most wall pieces one corridor may have (a 50 m corridor at the default piece length)
MAX_WALL_PIECES = 10_000


@dataclass(frozen=True)
class ObstacleSpec:
    """One ``[[obstacles]]`` entry as written (validated; see the module docstring)."""

    #: "box", "cylinder" (a peg) or "corridor" (two walls along a centre line)
    kind: str
    #: box / cylinder: centre on the floor [x, y] [m]
    at: tuple[float, ...] | None = None
    #: box: [length, width, height] [m]
    size: tuple[float, ...] | None = None
    #: box: heading of its length [rad]
    yaw: float = 0.0
    #: cylinder: radius [m]
    radius: float | None = None
    #: cylinder: height [m]
    height: float = 0.1
    #: corridor: centre line [[x, y], ...] [m] (at least 3 points), or follow_reference
    points: tuple[tuple[float, ...], ...] | None = None
    #: corridor: the centre line is the reference path, from behind the tail at t = 0 to ahead of
    #: the head at the end of the run
    follow_reference: bool = False
    #: corridor: clear width between the faces of the walls [m]
    width: float | None = None
    #: corridor: height of the walls [m]
    wall_height: float = 0.1
    #: corridor: thickness of the walls [m]
    wall_thickness: float = 0.02
    #: Coulomb friction of the obstacle's surface (combined with the robot part's by PyBullet)
    friction: float = 0.5
    #: shown on figures and in messages; unset: "<kind> <number>"
    label: str | None = None

    def __post_init__(self) -> None:
        require_choice(self, "kind", OBSTACLE_KINDS)
        require_positive(self, "height", "wall_height", "wall_thickness")
        if self.friction < 0:
            raise ConfigError("friction", self.friction, "must be >= 0")
        for name in ("height", "wall_height", "wall_thickness"):
            if getattr(self, name) > MAX_OBSTACLE_SIZE:
                raise ConfigError(name, getattr(self, name), f"must be <= {MAX_OBSTACLE_SIZE:g} m")
        used = {"box": {"at", "size", "yaw"}, "cylinder": {"at", "radius", "height"},
                "corridor": {"points", "follow_reference", "width", "wall_height", "wall_thickness"}}[self.kind]
        for name, default in (("at", None), ("size", None), ("yaw", 0.0), ("radius", None), ("points", None),
                              ("follow_reference", False), ("width", None), ("height", 0.1), ("wall_height", 0.1),
                              ("wall_thickness", 0.02)):
            if name not in used and getattr(self, name) != default:
                raise ConfigError(name, getattr(self, name), f'not used by kind = "{self.kind}"')
        if self.kind in ("box", "cylinder"):
            if self.at is None or len(self.at) != 2:
                raise ConfigError("at", self.at, f'kind = "{self.kind}" needs at = [x, y] (its centre on the floor)')
            _check_coordinates("at", self.at)
        if self.kind == "box" and (
            self.size is None or len(self.size) != 3 or not all(0 < v <= MAX_OBSTACLE_SIZE for v in self.size)
        ):
            raise ConfigError("size", self.size,
                              f"a box needs size = [length, width, height], each in (0, {MAX_OBSTACLE_SIZE:g}] m")
        if self.kind == "cylinder" and (self.radius is None or not 0 < self.radius <= MAX_OBSTACLE_SIZE):
            raise ConfigError("radius", self.radius, f"a cylinder needs a radius in (0, {MAX_OBSTACLE_SIZE:g}] m")
        if self.kind == "corridor":
            if self.width is None or not 0 < self.width <= MAX_OBSTACLE_SIZE:
                raise ConfigError("width", self.width, f"a corridor needs a width in (0, {MAX_OBSTACLE_SIZE:g}] m")
            if self.follow_reference == (self.points is not None):
                raise ConfigError("points", self.points,
                                  "a corridor needs either points = [[x, y], ...] or follow_reference = true (one)")
            if self.points is not None:
                if len(self.points) < 3:
                    raise ConfigError("points", self.points, "a corridor's centre line needs at least 3 points")
                for i, point in enumerate(self.points):
                    if len(point) != 2:
                        raise ConfigError(f"points[{i}]", list(point), "every point must be [x, y]")
                    _check_coordinates(f"points[{i}]", point)
                try:  # the centre line must make a path (distinct points, no cusp), and not too long a one
                    centre = path_from_points(np.asarray(self.points, dtype=float))
                except PlacementError as err:
                    raise ConfigError("points", self.points, str(err)) from None
                pieces = (centre.s_max - centre.s_min) / WALL_PIECE_LENGTH
                if pieces > MAX_WALL_PIECES:
                    length = centre.s_max - centre.s_min
                    raise ConfigError("points", self.points,
                                      f"the centre line is {length:.1f} m long: {pieces:,.0f} wall pieces per side "
                                      f"(limit {MAX_WALL_PIECES:,}); give a shorter corridor")

    def name(self, number: int) -> str:
        return self.label or f"{self.kind} {number}"


def _check_coordinates(name: str, values: tuple[float, ...]) -> None:
    if not all(-MAX_OBSTACLE_COORDINATE <= v <= MAX_OBSTACLE_COORDINATE for v in values):
        raise ConfigError(name, list(values),
                          f"coordinates must be in [-{MAX_OBSTACLE_COORDINATE:g}, {MAX_OBSTACLE_COORDINATE:g}] m")


@dataclass(frozen=True)
class Solid:
    """One rigid, fixed shape standing on the floor: a box or an upright cylinder."""

    shape: str  # "box" | "cylinder"
    x: float
    y: float
    yaw: float
    #: box: (length, width, height); cylinder: (2 radius, 2 radius, height)
    size: tuple[float, float, float]
    friction: float
    #: the obstacle it belongs to (its label)
    label: str

    @property
    def height(self) -> float:
        return self.size[2]

    def outline(self) -> FloatArray:
        """Its footprint on the floor as a closed polygon (4 corners, or 48 points of a circle), (k, 2)."""
        if self.shape == "cylinder":
            angle = np.linspace(0.0, 2 * np.pi, 48, endpoint=False)
            r = self.size[0] / 2
            return np.stack([self.x + r * np.cos(angle), self.y + r * np.sin(angle)], axis=1)
        half_l, half_w = self.size[0] / 2, self.size[1] / 2
        corners = np.array([[half_l, half_w], [-half_l, half_w], [-half_l, -half_w], [half_l, -half_w]])
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        out: FloatArray = corners @ np.array([[c, s], [-s, c]]) + np.array([self.x, self.y])
        return out


def corridor_solids(centre: ArcLengthPath, spec: ObstacleSpec, label: str, s_range: tuple[float, float] | None = None,
                    piece_length: float = WALL_PIECE_LENGTH) -> list[Solid]:
    """The wall pieces of a corridor along ``centre`` between the arc lengths ``s_range`` (default:
    all of it); see the module docstring."""
    assert spec.width is not None
    half = spec.width / 2
    offset = half + spec.wall_thickness / 2
    s_from, s_to = (centre.s_min, centre.s_max) if s_range is None else s_range
    s_from, s_to = max(s_from, centre.s_min), min(s_to, centre.s_max)
    count = max(2, math.ceil((s_to - s_from) / piece_length) + 1)
    if count - 1 > MAX_WALL_PIECES:
        raise ConfigError("points" if spec.points is not None else "follow_reference",
                          spec.points if spec.points is not None else True,
                          f"the corridor would need {count - 1:,} wall pieces per side (limit {MAX_WALL_PIECES:,}); "
                          "use a shorter centre line")
    s = np.linspace(s_from, s_to, count)
    points = centre.position(s)
    tangents = centre.tangent(s)
    normals = np.stack([-tangents[:, 1], tangents[:, 0]], axis=1)
    dense = centre.position(np.linspace(s_from, s_to, 8 * count))
    tree = cKDTree(dense)
    solids: list[Solid] = []
    for side, sign in (("left", 1.0), ("right", -1.0)):
        wall = points + sign * offset * normals  # centre line of the wall
        face = points + sign * half * normals  # its face towards the corridor
        clear = tree.query(face)[0] >= half - 1e-3 * half  # the face is not inside the corridor here
        for k in range(count - 1):
            if not (clear[k] and clear[k + 1]):
                continue
            a, b = wall[k], wall[k + 1]
            length = float(np.hypot(*(b - a)))
            if length < 1e-9:
                continue
            along = (b - a) / length
            # pieces overlap their neighbours by half a wall thickness at each end so that a bent wall
            # has no gaps -- but only where the face of that overhang stays out of the corridor (at
            # the end of a wall trimmed on the inside of a tight turn it would poke into it)
            inward = -sign * np.array([-along[1], along[0]]) * (spec.wall_thickness / 2)
            extend = []
            for end, direction in ((a, -along), (b, along)):
                corner = end + direction * (spec.wall_thickness / 2) + inward
                extend.append(spec.wall_thickness / 2 if tree.query(corner)[0] >= half - 1e-3 * half else 0.0)
            start, stop = a - along * extend[0], b + along * extend[1]
            mid = 0.5 * (start + stop)
            yaw = math.atan2(along[1], along[0])
            piece = Solid("box", float(mid[0]), float(mid[1]), yaw,
                          (length + extend[0] + extend[1], spec.wall_thickness, spec.wall_height),
                          spec.friction, f"{label} {side}")
            # a straight piece where the offset curve turns sharply (next to such a trim) can still cut
            # into the corridor with a corner: leave it out (a gap of a piece at the tip of a wall)
            if tree.query(_edge_points(piece.outline()))[0].min() >= half - FACE_TOLERANCE:
                solids.append(piece)
    return solids


def _edge_points(outline: FloatArray, per_edge: int = 5) -> FloatArray:
    """Points along every edge of a closed polygon."""
    ends = np.roll(outline, -1, axis=0)
    u = np.linspace(0.0, 1.0, per_edge, endpoint=False)[:, None, None]
    out: FloatArray = (outline + u * (ends - outline)).reshape(-1, 2)
    return out


def obstacle_solids(specs: tuple[ObstacleSpec, ...],
                    reference_centre: tuple[ArcLengthPath, float, float] | None = None) -> list[Solid]:
    """Every solid of every obstacle. ``reference_centre``: the reference path and the arc-length
    range a corridor with ``follow_reference`` follows (the part the run uses)."""
    solids: list[Solid] = []
    for number, spec in enumerate(specs, start=1):
        label = spec.name(number)
        if spec.kind == "box":
            assert spec.at is not None
            assert spec.size is not None
            solids.append(Solid("box", spec.at[0], spec.at[1], spec.yaw,
                                (spec.size[0], spec.size[1], spec.size[2]), spec.friction, label))
        elif spec.kind == "cylinder":
            assert spec.at is not None
            assert spec.radius is not None
            solids.append(Solid("cylinder", spec.at[0], spec.at[1], 0.0,
                                (2 * spec.radius, 2 * spec.radius, spec.height), spec.friction, label))
        else:
            if spec.follow_reference:
                if reference_centre is None:
                    raise ValueError(f"{label}: follow_reference needs the reference path")
                path, s_from, s_to = reference_centre
                solids.extend(corridor_solids(path, spec, label, (s_from, s_to)))
            else:
                assert spec.points is not None
                solids.extend(corridor_solids(path_from_points(np.asarray(spec.points, dtype=float)), spec, label))
    return solids
