"""The Foxglove layout of a run (``foxglove/snake_hil_run.json`` for n = 6; ``snake-hil layout N``
for any robot): the 3D robot, f_1..f_n, sigma / d / k, the plant's wheel loads and sideways wheel
speeds of links 2..n, the events and the bus traffic of either bus. Pure data: the topics and
fields are run.mcap's (:mod:`snake_hil.recording.mcap_run`), the same live or from a file."""

from __future__ import annotations

import json
from typing import Any

#: the robot of the committed layout foxglove/snake_hil_run.json
COMMITTED_LINKS = 6


def _plot(title: str, paths: list[tuple[str, str]]) -> dict[str, Any]:
    return {
        "title": title,
        "paths": [{"value": value, "enabled": True, "timestampMethod": "receiveTime", "label": label}
                  for value, label in paths],
        "showLegend": True,
        "legendDisplay": "floating",
        "isSynced": True,
    }


def foxglove_layout(n: int) -> dict[str, Any]:
    """The layout for an n-link robot, as Foxglove's *Import from file* reads it."""
    if n < 2:
        raise ValueError(f"n = {n}: a snake has at least 2 links")
    wheeled = range(2, n + 1)  # link 1, the head, has no wheels; /tracking.plant lists links 2..n
    robot = {
        "cameraState": {"distance": 1.6, "perspective": True, "phi": 50, "thetaOffset": 0, "targetOffset": [0, 0, 0]},
        "followMode": "follow-position",
        "followTf": "link1",
        "scene": {"enableStats": False},
        "transforms": {"showLabel": False, "axisScale": 0.3},
        "topics": {topic: {"visible": True} for topic in ("/scene/reference", "/scene/head_path",
                                                           "/scene/tracked_points")},
        "layers": {
            "grid": {"visible": True, "frameLocked": True, "label": "Floor", "instanceId": "grid",
                     "layerId": "foxglove.Grid", "frameId": "world", "size": 4, "divisions": 40, "lineWidth": 1,
                     "color": "#248eff40", "position": [0, 0, 0], "rotation": [0, 0, 0], "order": 1},
            "urdf": {"visible": True, "label": "snake (URDF)", "instanceId": "urdf", "layerId": "foxglove.Urdf",
                     "sourceType": "topic", "topic": "/robot_description", "order": 2},
        },
    }
    config: dict[str, Any] = {
        "3D!robot": robot,
        "Plot!f": _plot("tracking error f_i [m]",
                        [(f"/tracking.f[{i}]", "f_1 (head)" if i == 0 else f"f_{i + 1}") for i in range(n)]),
        "Plot!sigma": _plot("mode sigma, margin d [m], manipulability k",
                            [("/tracking.sigma", "sigma"), ("/tracking.d", "d"), ("/tracking.k", "k")]),
        "Plot!load": _plot(f"plant: wheel load [N] (links 2..{n})",
                           [(f"/tracking.plant.load[{k}]", f"link {link}") for k, link in enumerate(wheeled)]),
        "Plot!slip": _plot("plant: sideways wheel speed (slip) [m/s]",
                           [(f"/tracking.plant.slip[{k}]", f"link {link}") for k, link in enumerate(wheeled)]),
        "RosOut!events": {"searchTerms": [], "minLogLevel": 1, "topicToRender": "/log"},
        "RawMessages!packets": {"topicPath": "/dynamixel/packets", "diffEnabled": False, "expansion": "all"},
        "RawMessages!can": {"topicPath": "/can/frames", "diffEnabled": False, "expansion": "all"},
        "Tab!bus": {"activeTabIdx": 0, "tabs": [{"title": "Dynamixel packets", "layout": "RawMessages!packets"},
                                                {"title": "CAN frames", "layout": "RawMessages!can"}]},
    }
    layout = {
        "direction": "row", "splitPercentage": 55, "first": "3D!robot",
        "second": {
            "direction": "column", "splitPercentage": 60,
            "first": {
                "direction": "column", "splitPercentage": 50,
                "first": {"direction": "column", "splitPercentage": 55, "first": "Plot!f", "second": "Plot!sigma"},
                "second": {"direction": "row", "splitPercentage": 50, "first": "Plot!load", "second": "Plot!slip"},
            },
            "second": {"direction": "row", "splitPercentage": 50, "first": "RosOut!events", "second": "Tab!bus"},
        },
    }
    return {"configById": config, "globalVariables": {}, "userNodes": {}, "playbackConfig": {"speed": 1},
            "layout": layout}


def layout_json(n: int) -> str:
    """The layout as the file holds it (indented JSON, a final newline)."""
    return json.dumps(foxglove_layout(n), indent=2) + "\n"
