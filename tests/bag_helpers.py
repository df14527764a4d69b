"""Bags and point-cloud files written with the readers' own writers (rosbags, pypcd4, plyfile), for
the import tests. Field layouts as the drivers publish them."""

from __future__ import annotations

from pathlib import Path

import numpy as np

# (name, datatype, offset) per layout; datatypes: 2 uint8, 4 uint16, 6 uint32, 7 float32, 8 float64
LAYOUTS = {
    # velodyne_pointcloud PointXYZIRT: x y z, 4 bytes padding, intensity, ring, time; point_step 32
    "velodyne": ([("x", 7, 0), ("y", 7, 4), ("z", 7, 8), ("intensity", 7, 16), ("ring", 4, 20), ("time", 7, 24)], 32),
    # ouster-ros PointOS1: x y z pad, intensity, t, reflectivity, ring, ambient, range; point_step 48
    "ouster": ([("x", 7, 0), ("y", 7, 4), ("z", 7, 8), ("intensity", 7, 16), ("t", 6, 20), ("reflectivity", 4, 24),
                ("ring", 4, 26), ("ambient", 4, 28), ("range", 6, 32)], 48),
    # livox_ros_driver2 PointXYZRTLT: x y z, reflectivity (float), tag, line, timestamp (float64); point_step 26
    "livox": ([("x", 7, 0), ("y", 7, 4), ("z", 7, 8), ("reflectivity", 7, 12), ("tag", 2, 16), ("line", 2, 17),
               ("timestamp", 8, 18)], 26),
    # float64 coordinates
    "double": ([("x", 8, 0), ("y", 8, 8), ("z", 8, 16), ("intensity", 7, 24)], 28),
}
_NP = {2: "u1", 4: "u2", 6: "u4", 7: "f4", 8: "f8"}


def cloud_bytes(points: np.ndarray, layout: str, bigendian: bool = False) -> tuple[bytes, list, int]:
    """Points ``[N, 4]`` packed in ``layout``; the other fields get recognisable filler values."""
    fields, step = LAYOUTS[layout]
    o = ">" if bigendian else "<"
    dt = np.dtype({"names": [f[0] for f in fields], "formats": [o + _NP[f[1]] for f in fields],
                   "offsets": [f[2] for f in fields], "itemsize": step})
    rec = np.zeros(len(points), dtype=dt)
    for k, name in enumerate(("x", "y", "z")):
        rec[name] = points[:, k]
    inten = "reflectivity" if layout == "livox" else "intensity"
    rec[inten] = points[:, 3]
    for name, _typ, _ in fields:
        if name not in ("x", "y", "z", inten):
            rec[name] = np.arange(len(points)) % 200
    return rec.tobytes(), fields, step


def _header(T, stamp, frame_id: str):
    H = T["std_msgs/msg/Header"]
    if "seq" in H.__dataclass_fields__:  # ROS 1
        return H(seq=0, stamp=stamp, frame_id=frame_id)
    return H(stamp=stamp, frame_id=frame_id)


def pointcloud2(typestore, points: np.ndarray, stamp_ns: int, layout: str = "velodyne", bigendian: bool = False,
                is_dense: bool = True, fields_override: list | None = None):
    T = typestore.types
    data, fields, step = cloud_bytes(points, layout, bigendian)
    if fields_override is not None:
        fields = fields_override
    stamp = T["builtin_interfaces/msg/Time"](sec=int(stamp_ns // 10**9), nanosec=int(stamp_ns % 10**9))
    header = _header(T, stamp, "lidar")
    pf = [T["sensor_msgs/msg/PointField"](name=n, offset=off, datatype=d, count=1) for n, d, off in fields]
    return T["sensor_msgs/msg/PointCloud2"](header=header, height=1, width=len(points), fields=pf,
                                             is_bigendian=bigendian, point_step=step, row_step=step * len(points),
                                             data=np.frombuffer(data, dtype=np.uint8), is_dense=is_dense)


def odometry(typestore, T_world: np.ndarray, stamp_ns: int):
    from scipy.spatial.transform import Rotation

    T = typestore.types
    q = Rotation.from_matrix(T_world[:3, :3]).as_quat()  # x y z w
    stamp = T["builtin_interfaces/msg/Time"](sec=int(stamp_ns // 10**9), nanosec=int(stamp_ns % 10**9))
    header = _header(T, stamp, "odom")
    pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=T_world[0, 3], y=T_world[1, 3], z=T_world[2, 3]),
                                       orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))
    cov = np.zeros(36)
    return T["nav_msgs/msg/Odometry"](header=header, child_frame_id="lidar",
                                       pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
                                       twist=T["geometry_msgs/msg/TwistWithCovariance"](
                                           twist=T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=0., y=0., z=0.),
                                                                              angular=T["geometry_msgs/msg/Vector3"](x=0., y=0., z=0.)),
                                           covariance=cov))


def write_bag(path: Path, kind: str, topics: dict[str, list[tuple[int, object, str]]]) -> Path:
    """``topics``: name -> [(stamp_ns, msg, msgtype)]. kind: ros1 | sqlite3 | mcap (a ROS 2 folder) |
    mcapfile (the .mcap file alone)."""
    from rosbags.typesys import Stores, get_typestore

    if kind == "ros1":
        from rosbags.rosbag1 import Writer as W1

        ts = get_typestore(Stores.ROS1_NOETIC)
        with W1(path) as w:
            for topic, msgs in topics.items():
                conn = w.add_connection(topic, msgs[0][2], typestore=ts)
                for t, msg, typ in msgs:
                    w.write(conn, t, ts.serialize_ros1(msg, typ))
        return path
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = get_typestore(Stores.ROS2_HUMBLE)
    plugin = StoragePlugin.SQLITE3 if kind == "sqlite3" else StoragePlugin.MCAP
    with Writer(path, version=9, storage_plugin=plugin) as w:
        for topic, msgs in topics.items():
            conn = w.add_connection(topic, msgs[0][2], typestore=ts)
            for t, msg, typ in msgs:
                w.write(conn, t, ts.serialize_cdr(msg, typ))
    if kind == "mcapfile":
        f = next(Path(path).glob("*.mcap"))
        out = Path(path).with_suffix(".mcap")
        f.rename(out)
        import shutil

        shutil.rmtree(path)
        return out
    return path


def typestore_for(kind: str):
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if kind == "ros1" else Stores.ROS2_HUMBLE)
