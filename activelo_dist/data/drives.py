"""Readers of recorded drives: ROS 1 bags, ROS 2 bags (sqlite3 or MCAP), MCAP files, and folders
of PCD, PLY or KITTI ``.bin`` scans, behind one small interface.

``open_source(path)`` → a ``DriveSource`` whose ``scans(topic)`` yields ``(stamp_ns, points
[M, 4] float32 x y z intensity)`` in recording order and whose ``poses(topic)`` gives a pose topic
as ``(stamps_ns [K], T_world_sensor [K, 4, 4])``. Bags are read with ``rosbags`` (pure Python,
the reader KISS-ICP uses), PCD with ``pypcd4`` (ascii, binary, binary_compressed, any extra
field), PLY with ``plyfile``. No Ray here: the Ray Data job is ``pipeline/import_job.py``.

PointCloud2 (``pointcloud2_points``) is parsed from its declared fields: x, y, z as float32 or
float64, intensity under its usual names (``INTENSITY_NAMES``; 0 where there is none), any
padding and ``point_step`` (Velodyne, Ouster and Livox drivers all differ), row padding
(``row_step``), big-endian data (byte-swapped), and points with a non-finite coordinate dropped
(what ``is_dense = false`` announces). Every failure is a DataError naming the file, the topic
and the message.

Folder sources have no header stamps: ``times.txt`` in the folder (one time in seconds per scan,
KITTI style) where it exists, else file stems that are all numbers (seconds, or nanoseconds when
above 1e12), else ``frame / rate_hz``.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from activelo_dist.errors import DataError

logger = logging.getLogger(__name__)

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
POSE_TYPES = ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/TransformStamped")
# Intensity under the names drivers use, first match wins (Velodyne/Ouster/Hesai: intensity;
# Livox: reflectivity; some PCD exports: i).
INTENSITY_NAMES = ("intensity", "i", "reflectivity", "Intensity", "remission")
# sensor_msgs/PointField datatypes
_PF_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
SCAN_SUFFIXES = (".pcd", ".ply", ".bin")
SOURCE_KINDS = ("ros1", "ros2", "mcap", "pcd", "ply", "bin")
SUPPORTED = ("a ROS 1 .bag file, a ROS 2 bag folder (metadata.yaml with sqlite3 or MCAP storage), an .mcap file, "
             "or a folder of .pcd, .ply or KITTI .bin scans")


# ---------------------------------------------------------------------------------------------
# PointCloud2
# ---------------------------------------------------------------------------------------------
def pointcloud2_points(msg, where: str) -> np.ndarray:
    """A PointCloud2 message (rosbags' deserialised object) → ``[M, 4] float32`` x y z intensity.

    ``where`` names the file, topic and message in errors.
    """
    fields = {f.name: f for f in msg.fields}
    missing = [c for c in "xyz" if c not in fields]
    if missing:
        raise DataError(f"{where}: PointCloud2 has no {'/'.join(missing)} field (fields: {sorted(fields)})")
    n = int(msg.width) * int(msg.height)
    if n == 0:
        raise DataError(f"{where}: empty PointCloud2 (width {msg.width} x height {msg.height})")
    step = int(msg.point_step)
    order = ">" if msg.is_bigendian else "<"
    names: list[str] = []
    formats: list[str] = []
    offsets: list[int] = []
    for name in ("x", "y", "z", *INTENSITY_NAMES):
        f = fields.get(name)
        if f is None or (name in INTENSITY_NAMES and any(nm in INTENSITY_NAMES for nm in names)):
            continue
        code = _PF_DTYPES.get(int(f.datatype))
        if code is None:
            raise DataError(f"{where}: field {name!r} has unknown PointField datatype {f.datatype}")
        if name in "xyz" and code not in ("f4", "f8"):
            raise DataError(f"{where}: field {name!r} is {code}, expected float32 or float64 coordinates")
        if int(f.offset) + np.dtype(code).itemsize > step:
            raise DataError(f"{where}: field {name!r} at offset {f.offset} does not fit in point_step {step}")
        names.append(name)
        formats.append(order + code)
        offsets.append(int(f.offset))
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": step})
    data = np.asarray(msg.data, dtype=np.uint8)
    row = int(msg.width) * step
    row_step = int(msg.row_step) or row
    if row_step < row or len(data) < row_step * (int(msg.height) - 1) + row:
        raise DataError(f"{where}: PointCloud2 data has {len(data)} bytes, too few for {msg.height} rows of "
                        f"{msg.width} points x point_step {step} (row_step {msg.row_step})")
    if row_step != row:  # padded rows: drop the padding
        data = np.concatenate([data[r * row_step:r * row_step + row] for r in range(int(msg.height))])
    rec = np.frombuffer(data[: n * step].tobytes() if not data.flags.c_contiguous else data[: n * step], dtype=dtype)
    out = np.empty((n, 4), dtype=np.float32)
    for k, name in enumerate(names[:3]):
        out[:, k] = rec[name]
    out[:, 3] = rec[names[3]] if len(names) > 3 else 0.0
    finite = np.isfinite(out[:, :3]).all(axis=1)
    if not finite.all():  # is_dense = false: invalid returns are NaN
        out = out[finite]
    if len(out) == 0:
        raise DataError(f"{where}: PointCloud2 has no finite point ({n} points, all NaN/inf)")
    return out


# ---------------------------------------------------------------------------------------------
# pose messages
# ---------------------------------------------------------------------------------------------
def _quat_to_R(q) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()


def pose_message_matrix(msg, msgtype: str) -> np.ndarray:
    """``T_world_sensor [4, 4]`` of a nav_msgs/Odometry, PoseStamped or TransformStamped message."""
    T = np.eye(4)
    if msgtype == "nav_msgs/msg/Odometry":
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
    elif msgtype == "geometry_msgs/msg/PoseStamped":
        p, q = msg.pose.position, msg.pose.orientation
    else:
        p, q = msg.transform.translation, msg.transform.rotation
    T[:3, :3] = _quat_to_R(q)
    T[:3, 3] = [p.x, p.y, p.z]
    return T


def stamp_ns(msg) -> int:
    s = msg.header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


# ---------------------------------------------------------------------------------------------
# sources
# ---------------------------------------------------------------------------------------------
@dataclass
class TopicInfo:
    name: str
    msgtype: str
    count: int


class DriveSource:
    """One recorded drive: a bag, an MCAP file or a folder of scans."""

    kind: str = ""

    def __init__(self, path: Path):
        self.path = Path(path)

    @property
    def name(self) -> str:
        """Sequence id stem: the file name without its suffix, or the folder name."""
        return self.path.stem if self.path.is_file() else self.path.name

    def topics(self) -> list[TopicInfo]:
        return []

    def resolve_topic(self, topic: str | None) -> str:
        return ""

    def scans(self, topic: str) -> Iterator[tuple[int, np.ndarray]]:
        """(stamp ns, points) per scan; every source kind (BagSource, FolderSource) implements it."""
        raise NotImplementedError(f"{type(self).__name__} reads no scans")

    def poses(self, topic: str) -> tuple[np.ndarray, np.ndarray]:
        raise DataError(f"{self.path}: a {self.kind} folder has no pose topic (--pose-topic is for bags)")


class BagSource(DriveSource):
    """ROS 1 ``.bag``, ROS 2 bag folder (sqlite3 / MCAP storage) or a plain ``.mcap`` file, via rosbags."""

    def __init__(self, path: Path, kind: str):
        super().__init__(path)
        self.kind = kind

    def _reader(self):
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        # ROS 2 bags without embedded definitions (sqlite3) are read with the standard message types
        return AnyReader([self.path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))

    def _open(self):
        reader = self._reader()
        try:
            reader.open()
        except Exception as exc:  # rosbags raises its own error family and struct/OS errors
            raise DataError(f"{self.path}: cannot open the {self.kind} bag ({type(exc).__name__}: {exc})") from None
        return reader

    def topics(self) -> list[TopicInfo]:
        reader = self._open()
        try:
            return [TopicInfo(name, info.msgtype or "", int(info.msgcount)) for name, info in sorted(reader.topics.items())]
        finally:
            reader.close()

    def _listing(self, msgtype: str | tuple[str, ...]) -> str:
        types = (msgtype,) if isinstance(msgtype, str) else msgtype
        found = [t for t in self.topics() if t.msgtype in types]
        return ", ".join(f"{t.name} ({t.count} messages)" for t in found) or "none"

    def resolve_topic(self, topic: str | None) -> str:
        """The PointCloud2 topic: ``topic`` if given (and present), else the bag's only one."""
        clouds = [t for t in self.topics() if t.msgtype == POINTCLOUD2]
        if topic:
            if not any(t.name == topic for t in clouds):
                raise DataError(f"{self.path}: no PointCloud2 topic {topic!r}; PointCloud2 topics: "
                                f"{self._listing(POINTCLOUD2)}")
            return topic
        if not clouds:
            others = ", ".join(f"{t.name} [{t.msgtype}]" for t in self.topics()) or "none"
            raise DataError(f"{self.path}: no PointCloud2 topic (topics: {others})")
        if len(clouds) > 1:
            raise DataError(f"{self.path}: {len(clouds)} PointCloud2 topics, choose one with --topic: "
                            + ", ".join(f"{t.name} ({t.count} messages)" for t in clouds))
        return clouds[0].name

    def _messages(self, topic: str, types: tuple[str, ...]) -> Iterator[tuple[int, object, str]]:
        reader = self._open()
        try:
            conns = [c for c in reader.connections if c.topic == topic and c.msgtype in types]
            if not conns:
                raise DataError(f"{self.path}: no topic {topic!r} of type {' or '.join(types)}; such topics: "
                                f"{self._listing(types)}")
            k = 0
            it = reader.messages(connections=conns)
            while True:
                try:
                    conn, _t, raw = next(it)
                    msg = reader.deserialize(raw, conn.msgtype)
                except StopIteration:
                    return
                except Exception as exc:  # truncated or corrupt chunk / record
                    raise DataError(f"{self.path}: corrupt or truncated after {k} message(s) of {topic} "
                                    f"({type(exc).__name__}: {exc})") from None
                yield k, msg, conn.msgtype
                k += 1
        finally:
            reader.close()

    def scans(self, topic: str) -> Iterator[tuple[int, np.ndarray]]:
        for k, msg, _ in self._messages(topic, (POINTCLOUD2,)):
            yield stamp_ns(msg), pointcloud2_points(msg, f"{self.path}, topic {topic}, message {k}")

    def poses(self, topic: str) -> tuple[np.ndarray, np.ndarray]:
        stamps, T = [], []
        for _, msg, msgtype in self._messages(topic, POSE_TYPES):
            stamps.append(stamp_ns(msg))
            T.append(pose_message_matrix(msg, msgtype))
        if not stamps:
            raise DataError(f"{self.path}: pose topic {topic} has no message")
        return np.asarray(stamps, dtype=np.int64), np.stack(T)


def read_pcd(path: Path) -> np.ndarray:
    """A PCD file (ascii, binary or binary_compressed; any extra fields) → ``[M, 4] float32``."""
    from pypcd4 import PointCloud

    try:
        pc = PointCloud.from_path(path)
        names = list(pc.fields)
    except Exception as exc:  # unsupported DATA encoding, bad header, truncated body
        raise DataError(f"{path}: not a readable PCD file ({type(exc).__name__}: {exc})") from None
    return _columns_to_xyzi(path, names, lambda name: pc.numpy((name,))[:, 0])


def read_ply(path: Path) -> np.ndarray:
    """A PLY file's vertices (x, y, z, intensity where present) → ``[M, 4] float32``."""
    from plyfile import PlyData

    try:
        ply = PlyData.read(str(path))
        vertex = ply["vertex"]
        names = [p.name for p in vertex.properties]
    except Exception as exc:
        raise DataError(f"{path}: not a readable PLY file with a vertex element ({type(exc).__name__}: {exc})") from None
    return _columns_to_xyzi(path, names, lambda name: np.asarray(vertex[name]))


def _columns_to_xyzi(path: Path, names: list[str], column) -> np.ndarray:
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise DataError(f"{path}: no {'/'.join(missing)} field (fields: {names})")
    cols = [np.asarray(column(c)) for c in "xyz"]
    for c, v in zip("xyz", cols, strict=True):
        if v.dtype.kind != "f":
            raise DataError(f"{path}: field {c!r} is {v.dtype}, expected float32 or float64 coordinates")
    inten = next((n for n in INTENSITY_NAMES if n in names), None)
    out = np.empty((len(cols[0]), 4), dtype=np.float32)
    for k in range(3):
        out[:, k] = cols[k]
    out[:, 3] = np.asarray(column(inten)) if inten else 0.0
    out = out[np.isfinite(out[:, :3]).all(axis=1)]
    if len(out) == 0:
        raise DataError(f"{path}: no finite point")
    return out


def read_bin(path: Path) -> np.ndarray:
    """A KITTI velodyne ``.bin`` (float32 x y z intensity) → ``[M, 4] float32``."""
    from activelo_dist.data.kitti import read_scan

    return read_scan(path, 4)


_READERS = {".pcd": read_pcd, ".ply": read_ply, ".bin": read_bin}
_NUMBER = re.compile(r"^\d+(\.\d+)?$")


class FolderSource(DriveSource):
    """A folder of ``.pcd``, ``.ply`` or ``.bin`` scans (or a ``velodyne/`` folder of ``.bin``),
    in file-name order."""

    def __init__(self, path: Path, files: list[Path], kind: str, rate_hz: float = 10.0):
        super().__init__(path)
        self.files = files
        self.kind = kind
        self.rate_hz = rate_hz

    def stamps_ns(self) -> np.ndarray:
        times = self.path / "times.txt"
        if times.is_file():
            from activelo_dist.data.kitti import load_times

            t = load_times(times)
            if len(t) != len(self.files):
                raise DataError(f"{times}: {len(t)} times for {len(self.files)} scans (expected one per scan)")
            return np.round(t * 1e9).astype(np.int64)
        stems = [f.stem for f in self.files]
        if all(_NUMBER.match(s) for s in stems):
            v = np.asarray([float(s) for s in stems])
            if len(v) and v.max() > 1e12:  # nanoseconds
                return np.asarray([int(s.split(".")[0]) for s in stems], dtype=np.int64)
            if len(v) < 2 or np.all(np.diff(v) > 0) and v.max() > 1e5:  # seconds since an epoch
                return np.round(v * 1e9).astype(np.int64)
        return np.round(np.arange(len(self.files)) / self.rate_hz * 1e9).astype(np.int64)

    def scans(self, topic: str) -> Iterator[tuple[int, np.ndarray]]:
        reader = _READERS[self.files[0].suffix]
        for t, f in zip(self.stamps_ns(), self.files, strict=True):
            yield int(t), reader(f)


def _scan_files(folder: Path) -> tuple[list[Path], str] | None:
    try:
        files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in SCAN_SUFFIXES]
    except OSError as exc:
        raise DataError(f"{folder}: cannot list ({exc.strerror or exc})") from None
    if not files:
        return None
    kinds = sorted({p.suffix.lower() for p in files})
    if len(kinds) > 1:
        raise DataError(f"{folder}: mixes scan formats {kinds}; keep one format per folder")
    return sorted(files), kinds[0].lstrip(".")


def open_source(path: str | Path, rate_hz: float = 10.0) -> DriveSource:
    """The reader for ``path`` or a DataError saying it is no supported source."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: not found")
    if path.is_file():
        suffix = path.suffix.lower()
        if suffix == ".bag":
            return BagSource(path, "ros1")
        if suffix == ".mcap":
            return BagSource(path, "mcap")
        raise DataError(f"{path}: not a supported source ({SUPPORTED})")
    if (path / "metadata.yaml").is_file():
        return BagSource(path, "ros2")
    for folder in (path, path / "velodyne"):
        if folder.is_dir() and (found := _scan_files(folder)) is not None:
            files, kind = found
            return FolderSource(path, files, kind, rate_hz)  # the sequence id and times.txt: the given folder
    raise DataError(f"{path}: not a supported source ({SUPPORTED})")
