"""``mwmr run --bag DIR``: a co-simulation's log as a ROS 2 bag (MCAP), docs/design.md §6.1.

The layout is :data:`identification.bag.DEFAULT_LAYOUT`, so ``mwmr identify DIR`` reads it
without ``--topics``: ``/joint_states`` (``sensor_msgs/msg/JointState``: joints
wheel1..wheel4, ``position`` the encoder angles theta1..4 [rad], ``velocity`` w1..4
[rad/s], ``effort`` the torques tau1..4 [N m]) and ``/pose`` (``geometry_msgs/msg/
PoseStamped``, frame ``world``: x, y and the heading phi as a quaternion about z), one
message each per log row, stamped with the row's time.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from identification.bag import DEFAULT_LAYOUT, WHEEL_JOINTS


def write_bag(log: pd.DataFrame, folder: str | Path) -> Path:
    """Write ``log`` (the master's log columns) as an MCAP rosbag2 folder.

    Parameters
    ----------
    log : pandas.DataFrame
        The log of :func:`mwmr.master.run_scenario` (``time``, ``x y phi``, ``w1..4``,
        ``tau1..4``, ``theta1..4``).
    folder : str or Path
        The bag folder; it must not exist yet (rosbag2 writers refuse to overwrite).

    Returns
    -------
    Path
        ``folder``.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    t = ts.types
    folder = Path(folder)
    wheels, pose = DEFAULT_LAYOUT.wheels.topic, DEFAULT_LAYOUT.pose.topic
    with Writer(folder, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        cj = writer.add_connection(wheels, "sensor_msgs/msg/JointState", typestore=ts)
        cp = writer.add_connection(pose, "geometry_msgs/msg/PoseStamped", typestore=ts)
        cols = {k: np.ascontiguousarray(log[[f"{k}{i}" for i in range(1, 5)]], dtype=float)
                for k in ("theta", "w", "tau")}
        for k, row in enumerate(log[["time", "x", "y", "phi"]].to_numpy(dtype=float)):
            ns = int(round(row[0] * 1e9))
            stamp = t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
            joint = t["sensor_msgs/msg/JointState"](
                header=t["std_msgs/msg/Header"](stamp=stamp, frame_id="base"),
                name=list(WHEEL_JOINTS), position=cols["theta"][k],
                velocity=cols["w"][k], effort=cols["tau"][k])
            half = 0.5 * row[3]
            msg = t["geometry_msgs/msg/PoseStamped"](
                header=t["std_msgs/msg/Header"](stamp=stamp, frame_id="world"),
                pose=t["geometry_msgs/msg/Pose"](
                    position=t["geometry_msgs/msg/Point"](x=row[1], y=row[2], z=0.0),
                    orientation=t["geometry_msgs/msg/Quaternion"](
                        x=0.0, y=0.0, z=float(np.sin(half)), w=float(np.cos(half)))))
            writer.write(cj, ns, ts.serialize_cdr(joint, "sensor_msgs/msg/JointState"))
            writer.write(cp, ns, ts.serialize_cdr(msg, "geometry_msgs/msg/PoseStamped"))
    return folder
