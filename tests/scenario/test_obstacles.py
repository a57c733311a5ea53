"""[[obstacles]]: what a scenario may declare, and the corridor the generator builds from it."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from snake_hil.run_setup import prepare
from snake_hil.scenario import ScenarioError, load_scenario, scenario_from_dict, scenario_to_toml
from snake_hil.scenario.obstacles import ObstacleSpec, obstacle_solids
from tests.paths import SCENARIOS

pytestmark = pytest.mark.slow  # physics runs and processes: not in the fast tier (make check)

CORRIDORS = ["corridor_n6_case1", "corridor_n6_case2", "corridor_n8_case1", "corridor_n8_case2"]


def with_obstacles(*obstacles: dict, reference: dict | None = None) -> dict:
    return {"spec": 1, "robot": {"n": 6}, "obstacles": list(obstacles),
            **({"reference": reference} if reference else {})}


@pytest.mark.parametrize(("entry", "message"), [
    ({"kind": "wall"}, "kind = 'wall': must be one of"),
    ({"kind": "box", "at": [0.0, 0.0]}, "size"),
    ({"kind": "box", "at": [0.0], "size": [0.1, 0.1, 0.1]}, "at = [x, y]"),
    ({"kind": "box", "at": [0.0, 0.0], "size": [0.1, -0.1, 0.1]}, "size"),
    ({"kind": "cylinder", "at": [0.0, 0.0]}, "radius"),
    ({"kind": "cylinder", "at": [0.0, 0.0], "radius": 0.02, "width": 0.3},
     'width = 0.3: not used by kind = "cylinder"'),
    ({"kind": "corridor", "width": 0.3}, "either points"),
    ({"kind": "corridor", "width": 0.3, "follow_reference": True, "points": [[0, 0], [1, 0], [2, 0]]}, "either points"),
    ({"kind": "corridor", "follow_reference": True}, "width"),
    ({"kind": "corridor", "width": 0.3, "points": [[0, 0], [1, 0]]}, "at least 3 points"),
    ({"kind": "box", "at": [0.0, 0.0], "size": [0.1, 0.1, 0.1], "colour": "red"}, "unknown key 'colour'"),
    ({"kind": "box", "at": [0.0, 0.0], "size": [0.1, 0.1, 0.1], "height": 0.3},
     'height = 0.3: not used by kind = "box"'),
    ({"kind": "corridor", "width": 0.3, "points": [[0, 0], [1, 0], [1, 0], [2, 0]]}, "repeats point 1"),
    ({"kind": "corridor", "width": 0.3, "points": [[0, 0], [100, 0], [200, 0]]}, "wall pieces per side"),
])
def test_bad_obstacles_are_refused_naming_the_entry_and_key(entry: dict, message: str) -> None:
    with pytest.raises(ScenarioError, match="obstacles #1") as err:
        scenario_from_dict(with_obstacles(entry), "x.toml")
    assert message in str(err.value)


def test_a_corridor_cannot_follow_a_live_path() -> None:
    data = with_obstacles({"kind": "corridor", "width": 0.3, "follow_reference": True}, reference={"path": "live"})
    with pytest.raises(ScenarioError, match="follow_reference = true: with \\[reference\\] path = \"live\""):
        scenario_from_dict(data, "x.toml")


def test_obstacles_survive_the_resolved_scenario_file(tmp_path) -> None:
    data = with_obstacles({"kind": "box", "at": [0.3, 0.1], "size": [0.1, 0.05, 0.1], "yaw": 0.3, "label": "crate"},
                          {"kind": "cylinder", "at": [0.5, -0.1], "radius": 0.02})
    scenario = scenario_from_dict(data, "x.toml")
    path = tmp_path / "resolved.toml"
    path.write_text(scenario_to_toml(scenario))
    again = load_scenario(path)
    assert again.obstacles == scenario.obstacles
    solids = obstacle_solids(again.obstacles)
    assert [s.label for s in solids] == ["crate", "cylinder 2"]
    assert solids[0].outline().shape == (4, 2)
    assert np.allclose(np.linalg.norm(solids[1].outline() - [0.5, -0.1], axis=1), 0.02)


@pytest.mark.parametrize("name", CORRIDORS)
def test_corridor_walls_keep_half_the_width_from_the_path_everywhere(name: str) -> None:
    """Independent check on the built solids: every point of every wall piece's outline is at least
    width / 2 from the part of the reference path the corridor follows (0.5 mm tolerance), and the
    walls are there on both sides along the whole run (no long gaps)."""
    scenario = load_scenario(SCENARIOS / f"{name}.toml")
    setup = prepare(scenario)
    solids = setup.obstacle_solids()
    spec = scenario.obstacles[0]
    assert spec.width == 0.28
    s_tail = float(setup.reference.start_arcs[-1]) - 0.15
    s_head = scenario.reference.speed * scenario.run.duration + 0.15
    centre = setup.path.position(np.linspace(s_tail, s_head, 200_000))
    tree = cKDTree(centre)
    closest = min(float(tree.query(np.concatenate([
        np.linspace(o, np.roll(o, -1, axis=0), 25).reshape(-1, 2) for o in [solid.outline()]
    ]))[0].min()) for solid in solids)
    assert closest >= 0.14 - 5e-4
    # both walls run the corridor's length: from every point of the path, a piece of each within
    # 0.2 m (0.15 m across, more where the inner wall of a tight turn was trimmed: 0.19 m measured)
    for side in ("left", "right"):
        mine = np.array([[s.x, s.y] for s in solids if s.label.endswith(side)])
        nearest = cKDTree(mine).query(centre[::100])[0]
        assert nearest.max() < 0.2


def test_corridor_from_points_is_a_straight_channel() -> None:
    spec = ObstacleSpec(kind="corridor", points=((0.0, 0.0), (0.5, 0.0), (1.0, 0.0)), width=0.2)
    solids = obstacle_solids((spec,))
    ys = sorted({round(s.y, 9) for s in solids})
    assert ys == [-0.11, 0.11]  # wall centres at width / 2 + thickness / 2
    length = sum(s.size[0] for s in solids if s.y > 0)
    assert 1.0 <= length <= 1.0 + 0.02 * len(solids)  # the whole length, overlaps of half a thickness
