"""Identification logs from ROS 2 bags (docs/design.md §6.1), read with ``rosbags``.

A bag is a rosbag2 folder (MCAP or sqlite3 storage). A topic map (TOML, :class:`TopicMap`)
names where the wheel angles and torques and the pose are; its defaults are the layout
``mwmr run --bag`` writes (:data:`DEFAULT_LAYOUT`)::

    [wheels]                      # e.g. sensor_msgs/msg/JointState
    topic = "/joint_states"
    joints = ["wheel1", "wheel2", "wheel3", "wheel4"]   # names in msg.name, wheels 1..4
    angle = "position"            # array field: cumulative wheel angle [rad]
    effort = "effort"             # array field: wheel torque [N m]

    [pose]                        # e.g. geometry_msgs/msg/PoseStamped
    topic = "/pose"
    position = "pose.position"    # field with x, y [m]
    orientation = "pose.orientation"   # quaternion; the heading is its yaw

Time stamps are the messages' ``header.stamp`` (the bag's receive time for messages without
a header); each topic's must increase strictly. One time base, choices:

* the wheel messages are the samples (encoders and torques come together); if their stamps
  are not uniform (within :data:`identification.data.TIME_JITTER`), they are resampled onto
  a uniform grid of their median step: angles interpolated linearly, torques taken from the
  latest message at or before each instant (a held torque);
* the pose is interpolated linearly onto that time base (the heading unwrapped first), and
  the time base is cut to where both topics have data.

The result goes through the checks of :func:`identification.data.from_frame`. Every problem
(missing topic, joint or field, an empty topic, stamps that do not increase) is an
:class:`~identification.data.IdentificationError` naming the bag and what is missing.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from identification.data import TIME_JITTER, IdentData, IdentificationError, from_frame

WHEEL_JOINTS = ("wheel1", "wheel2", "wheel3", "wheel4")


class WheelTopic(BaseModel):
    """``[wheels]`` of a topic map: the wheel angles and torques."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    topic: str = Field("/joint_states", description="topic of the wheel messages")
    joints: tuple[str, str, str, str] = Field(
        WHEEL_JOINTS, description="joint names (msg.name) of wheels 1..4")
    angle: str = Field("position", description="array field of the cumulative angles [rad]")
    effort: str = Field("effort", description="array field of the torques [N m]")


class PoseTopic(BaseModel):
    """``[pose]`` of a topic map: the measured pose."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    topic: str = Field("/pose", description="topic of the pose messages")
    position: str = Field("pose.position", description="field with x, y [m]")
    orientation: str = Field("pose.orientation",
                             description="quaternion field (x, y, z, w); heading = yaw")


class TopicMap(BaseModel):
    """Where a bag keeps what identification needs (module docstring)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    wheels: WheelTopic = WheelTopic()
    pose: PoseTopic = PoseTopic()


DEFAULT_LAYOUT = TopicMap()
"""The layout of ``mwmr run --bag`` (JointState on /joint_states, PoseStamped on /pose)."""


def load_topic_map(path: str | Path) -> TopicMap:
    """Read a topic map TOML.

    Parameters
    ----------
    path : str or Path
        The TOML file.

    Returns
    -------
    TopicMap
        The map (defaults for what the file leaves out).

    Raises
    ------
    IdentificationError
        If the file cannot be read or a key is unknown or of the wrong type.
    """
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise IdentificationError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise IdentificationError(f"{path}: cannot read as TOML: {exc}") from None
    try:
        return TopicMap.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(x) for x in err["loc"])
        raise IdentificationError(f"{path}: {where}: {err['msg']}") from None


def _field(msg: object, path: str, source: str, topic: str) -> object:
    value = msg
    for part in path.split("."):
        if not hasattr(value, part):
            raise IdentificationError(
                f"{source}: topic {topic} ({msg.__msgtype__}) has no field {path!r}")
        value = getattr(value, part)
    return value


def _stamp(msg: object, fallback_ns: int) -> float:
    header = getattr(msg, "header", None)
    if header is None:
        return fallback_ns * 1e-9
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def _messages(reader, topic: str, source: str) -> list[tuple[float, object]]:
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        have = ", ".join(sorted({c.topic for c in reader.connections})) or "none"
        raise IdentificationError(f"{source}: no topic {topic} (the bag has: {have})")
    out = []
    for conn, t, raw in reader.messages(connections=conns):
        msg = reader.deserialize(raw, conn.msgtype)
        out.append((_stamp(msg, t), msg))
    if not out:
        raise IdentificationError(f"{source}: topic {topic} is empty")
    stamps = np.array([s for s, _ in out])
    bad = np.flatnonzero(np.diff(stamps) <= 0.0)
    if bad.size:
        k = int(bad[0])
        raise IdentificationError(
            f"{source}: topic {topic}: time stamps do not increase: message {k + 1} at "
            f"{stamps[k + 1]:.9f} s after {stamps[k]:.9f} s")
    return out


def _wheels(items, spec: WheelTopic, source: str) -> tuple[np.ndarray, np.ndarray,
                                                            np.ndarray]:
    times = np.array([s for s, _ in items])
    angles, efforts = np.empty((len(items), 4)), np.empty((len(items), 4))
    for k, (_, msg) in enumerate(items):
        names = list(_field(msg, "name", source, spec.topic))
        missing = [j for j in spec.joints if j not in names]
        if missing:
            raise IdentificationError(
                f"{source}: topic {spec.topic} message {k}: no joint(s) {', '.join(missing)}"
                f" (names: {', '.join(names) or 'none'})")
        idx = [names.index(j) for j in spec.joints]
        for out, field in ((angles, spec.angle), (efforts, spec.effort)):
            values = np.asarray(_field(msg, field, source, spec.topic), dtype=float)
            if len(values) != len(names):
                raise IdentificationError(
                    f"{source}: topic {spec.topic} message {k}: field {field!r} has "
                    f"{len(values)} values for {len(names)} joints")
            out[k] = values[idx]
    return times, angles, efforts


def _pose(items, spec: PoseTopic, source: str) -> tuple[np.ndarray, np.ndarray]:
    times = np.array([s for s, _ in items])
    pose = np.empty((len(items), 3))
    for k, (_, msg) in enumerate(items):
        p = _field(msg, spec.position, source, spec.topic)
        q = _field(msg, spec.orientation, source, spec.topic)
        for obj, names, path in ((p, "xy", spec.position), (q, "xyzw", spec.orientation)):
            for n in names:
                if not hasattr(obj, n):
                    raise IdentificationError(f"{source}: topic {spec.topic}: field "
                                              f"{path}.{n} missing")
        yaw = np.arctan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y**2 + q.z**2))
        pose[k] = (p.x, p.y, yaw)
    pose[:, 2] = np.unwrap(pose[:, 2])
    return times, pose


def load_bag(path: str | Path, topics: TopicMap = DEFAULT_LAYOUT) -> IdentData:
    """Read an identification log from the rosbag2 folder at ``path`` (module docstring).

    Parameters
    ----------
    path : str or Path
        The bag folder (MCAP or sqlite3 storage).
    topics : TopicMap
        Where the wheels and the pose are (default: the layout of ``mwmr run --bag``).

    Returns
    -------
    IdentData
        The log on one uniform time base.

    Raises
    ------
    IdentificationError
        Naming the bag and what is missing or wrong (module docstring).
    """
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    source = str(path)
    if not path.is_dir():
        raise IdentificationError(f"{source}: not a rosbag2 folder")
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as exc:  # rosbags raises its own error types for unreadable bags
        raise IdentificationError(f"{source}: cannot read as a ROS 2 bag: {exc}") from None
    try:
        wheel_items = _messages(reader, topics.wheels.topic, source)
        pose_items = _messages(reader, topics.pose.topic, source)
    finally:
        reader.close()
    t, angles, efforts = _wheels(wheel_items, topics.wheels, source)
    tp, pose = _pose(pose_items, topics.pose, source)
    step = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    if len(t) > 1 and np.abs(np.diff(t) - step).max() > TIME_JITTER * step:
        grid = t[0] + step * np.arange(int(np.floor((t[-1] - t[0]) / step + 1e-9)) + 1)
        angles = np.column_stack([np.interp(grid, t, a) for a in angles.T])
        efforts = efforts[np.searchsorted(t, grid, side="right") - 1]
        t = grid
    keep = (t >= tp[0]) & (t <= tp[-1])
    if not keep.any():
        raise IdentificationError(f"{source}: the pose ({tp[0]:.3f}..{tp[-1]:.3f} s) and "
                                  f"the wheels ({t[0]:.3f}..{t[-1]:.3f} s) do not overlap")
    t, angles, efforts = t[keep], angles[keep], efforts[keep]
    cols = {"time": t - t[0]}
    cols.update({f"tau{i + 1}": efforts[:, i] for i in range(4)})
    cols.update({f"theta{i + 1}": angles[:, i] for i in range(4)})
    cols.update({name: np.interp(t, tp, pose[:, i]) for i, name in enumerate("xy")})
    cols["phi"] = np.interp(t, tp, pose[:, 2])
    return from_frame(pd.DataFrame(cols), source=source)
