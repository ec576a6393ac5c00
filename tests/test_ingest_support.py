"""Helpers shared by the ingest tests: ROS 2 message definitions, writers, mappings (no tests here)."""

from __future__ import annotations

from pathlib import Path

import yaml

CORPUS = Path(__file__).resolve().parent / "data" / "mcap-corpus"
T0 = 1_700_000_000_000_000_000  # ns

HEADER = """================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
"""
JOINT_STATE = (
    """std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
"""
    + HEADER
)
POSE_STAMPED = (
    """std_msgs/Header header
geometry_msgs/Pose pose
"""
    + HEADER
    + """================================================================================
MSG: geometry_msgs/Pose
Point position
Quaternion orientation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x 0
float64 y 0
float64 z 0
float64 w 1
"""
)
FLOAT64 = "float64 data\n"
STRING = "string data\n"


def stamp(t_ns: int) -> dict:
    return {"sec": t_ns // 1_000_000_000, "nanosec": t_ns % 1_000_000_000}


def header(t_ns: int) -> dict:
    return {"stamp": stamp(t_ns), "frame_id": "base"}


def write_ros2(path: Path, messages: list[tuple[str, str, dict, int]], **writer_kw) -> Path:
    """Write ``(topic, type, message dict, log_time_ns)`` with mcap-ros2-support's writer."""
    from mcap_ros2.writer import Writer

    defs = {
        "sensor_msgs/msg/JointState": JOINT_STATE,
        "geometry_msgs/msg/PoseStamped": POSE_STAMPED,
        "std_msgs/msg/Float64": FLOAT64,
        "std_msgs/msg/String": STRING,
    }
    with open(path, "wb") as f:
        w = Writer(f, **writer_kw)
        schemas = {}
        for topic, typ, msg, t in messages:
            if typ not in schemas:
                schemas[typ] = w.register_msgdef(typ, defs[typ])
            w.write_message(topic, schemas[typ], msg, log_time=t)
        w.finish()
    return path


def write_mapping(
    path: Path, state: list, action: list | None = None, labels: str | None = None, **clock
) -> Path:
    """A mapping file; state/action entries are ``(name, path)``, ``(name, path, interpolate)`` or a dict
    written as given (``{"name": "d", "distance": [...]}``)."""

    def entries(xs):
        out = []
        for x in xs:
            if isinstance(x, dict):
                out.append(x)
                continue
            e = {"name": x[0], "path": x[1]}
            if len(x) > 2:
                e["interpolate"] = x[2]
            out.append(e)
        return out

    doc = {"format": "itmcd.mapping/1", "clock": {"rate_hz": 20.0, **clock}, "state": entries(state)}
    if action:
        doc["action"] = entries(action)
    if labels:
        doc["labels"] = {"path": labels}
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path
