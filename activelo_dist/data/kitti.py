"""KITTI odometry layout: reader and writer.

Layout (real KITTI drops in)::

    <root>/sequences/<id>/velodyne/NNNNNN.bin   float32 points, ``point_columns`` per point
    <root>/sequences/<id>/calib.txt             P0..P3 and ``Tr`` (velodyne -> camera-0)
    <root>/sequences/<id>/times.txt             one timestamp (s) per frame
    <root>/poses/<id>.txt                       3x4 row-major camera-0 poses, one line per frame
    <root>/poses_est/<method>/<id>.txt          an estimated trajectory (``activelo data trajectories``),
                                                same format, one line per frame; never ground truth

A sequence may have no pose file at all (an unlabelled pool sequence): scans, times and calib are
read as usual, ``has_poses`` is False and ``poses`` raises DataError naming the missing file.
Poses in memory are ``T_world_lidar [N, 4, 4] float64`` with ``T_lidar = inv(Tr) @ T_cam @ Tr``.
Scans are matched to poses by frame number (file name); a pose file may cover more frames than
there are scans. Scans are read lazily, one at a time.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
import stat
from collections.abc import Iterable, Iterator
from functools import cached_property
from pathlib import Path

import numpy as np

from activelo_dist.data.outputs import temp_path
from activelo_dist.errors import DataError

logger = logging.getLogger(__name__)

# Only six-digit names are frames (KITTI's NNNNNN.bin); other .bin names are an error where they
# would map to a frame (``1.bin`` and ``000001.bin``) and are otherwise ignored with a warning.
_SCAN_RE = re.compile(r"^(\d{6})\.bin$")
_LOOSE_SCAN_RE = re.compile(r"^(\d+)\.bin$")
# Plausibility bounds checked at read time: no LiDAR returns points farther than this (m), and no
# pose translation / rotation entry of a real trajectory is this large. Finite values beyond them
# (3e38 coordinates, 1e300 pose entries) overflow later stages, so they are rejected here.
MAX_POINT_COORD_M = 1.0e5
MAX_POSE_VALUE = 1.0e8
# Estimated trajectories live beside the ground truth, never in poses/ (``KittiSequence.trajectory``).
ESTIMATES_DIR = "poses_est"
TRAJECTORY_SOURCES = ("auto", "gt", "estimated")
# Sequence ids become folder and file names: no separators, no "..", printable, at most 128 characters.
_SEQUENCE_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,127}$")


def check_sequence_id(sequence_id: str, source: str = "sequence id") -> str:
    """``sequence_id`` if it is a safe folder/file name, else DataError naming it."""
    sid = str(sequence_id)
    if not _SEQUENCE_ID_RE.match(sid) or ".." in sid:
        raise DataError(
            f"{source}: sequence id {sid!r} is not allowed (letters, digits, '_', '-', '+', '.'; "
            "no path separators, no '..', at most 128 characters)"
        )
    return sid


# ---------------------------------------------------------------------------------------------
# text files
# ---------------------------------------------------------------------------------------------
def _read_lines(path: Path) -> list[str]:
    try:
        text = path.read_bytes().decode("utf-8", errors="strict")
    except FileNotFoundError:
        raise DataError(f"{path}: file not found") from None
    except OSError as exc:  # permission denied, a directory, I/O error
        raise DataError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise DataError(f"{path}: not a text file ({exc})") from None
    # splitlines() accepts \n, \r\n and \r.
    return text.splitlines()


def load_poses_file(path: str | Path) -> np.ndarray:
    """Read a KITTI pose file (12 numbers per line, 3x4 row-major). ``-> [N, 4, 4]``."""
    path = Path(path)
    rows = []
    for lineno, line in enumerate(_read_lines(path), start=1):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != 12:
            raise DataError(f"{path}, line {lineno}: expected 12 numbers (3x4 pose), found {len(parts)}")
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise DataError(f"{path}, line {lineno}: not a number in {line.strip()[:80]!r}") from None
        if not np.all(np.isfinite(vals)):
            raise DataError(f"{path}, line {lineno}: pose contains NaN or inf")
        if np.max(np.abs(vals)) > MAX_POSE_VALUE:
            raise DataError(f"{path}, line {lineno}: pose value {max(vals, key=abs):.3g} is out of range "
                            f"(|value| <= {MAX_POSE_VALUE:.0e})")
        rows.append(vals)
    if not rows:
        raise DataError(f"{path}: no poses in file")
    T = np.zeros((len(rows), 4, 4))
    T[:, :3, :] = np.asarray(rows).reshape(-1, 3, 4)
    T[:, 3, 3] = 1.0
    return T


def load_calib_tr(path: str | Path) -> np.ndarray:
    """Read ``Tr`` (velodyne -> camera-0) from a KITTI calib.txt. ``-> [4, 4]``."""
    path = Path(path)
    for lineno, line in enumerate(_read_lines(path), start=1):
        key, _, rest = line.partition(":")
        if key.strip() in ("Tr", "Tr_velo_to_cam"):
            parts = rest.split()
            if len(parts) != 12:
                raise DataError(f"{path}, line {lineno}: 'Tr' needs 12 numbers, found {len(parts)}")
            try:
                vals = np.asarray([float(p) for p in parts])
            except ValueError:
                raise DataError(f"{path}, line {lineno}: 'Tr' has a value that is not a number") from None
            Tr = np.eye(4)
            Tr[:3, :] = vals.reshape(3, 4)
            return Tr
    raise DataError(f"{path}: no 'Tr' entry (velodyne -> camera transform); expected a line 'Tr: <12 numbers>'")


def load_times(path: str | Path) -> np.ndarray:
    path = Path(path)
    vals = []
    for lineno, line in enumerate(_read_lines(path), start=1):
        if not line.strip():
            continue
        try:
            vals.append(float(line.split()[0]))
        except ValueError:
            raise DataError(f"{path}, line {lineno}: timestamp is not a number: {line.strip()[:40]!r}") from None
    return np.asarray(vals, dtype=np.float64)


def cam_to_lidar(T_cam: np.ndarray, Tr: np.ndarray) -> np.ndarray:
    """Camera-0-frame poses to LiDAR-frame poses: ``inv(Tr) @ T_cam @ Tr``.

    KITTI's Tr is not exactly orthonormal (rounded), so the true matrix inverse is used (not the
    rigid-transform inverse) to keep ``lidar_to_cam(cam_to_lidar(T))`` an exact round trip.
    """
    return np.linalg.inv(Tr) @ T_cam @ Tr


def lidar_to_cam(T_lidar: np.ndarray, Tr: np.ndarray) -> np.ndarray:
    """Inverse of ``cam_to_lidar``: ``Tr @ T_lidar @ inv(Tr)``."""
    return Tr @ T_lidar @ np.linalg.inv(Tr)


# ---------------------------------------------------------------------------------------------
# scans
# ---------------------------------------------------------------------------------------------
def read_scan(path: str | Path, point_columns: int = 4) -> np.ndarray:
    """Read one velodyne .bin. ``-> [M, point_columns] float32`` with only finite points.

    Raises DataError for a size that is not a multiple of the point size or a scan with no
    finite point; NaN/inf points in an otherwise valid scan are dropped with a warning.
    """
    path = Path(path)
    try:
        st = path.stat()
    except FileNotFoundError:
        raise DataError(f"{path}: scan file not found") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read scan ({exc.strerror or exc})") from None
    if not stat.S_ISREG(st.st_mode):  # a FIFO would block the reader forever, a device never ends
        raise DataError(f"{path}: not a regular file ({_file_kind(st.st_mode)}); only regular files are read as scans")
    size = st.st_size
    point_bytes = 4 * point_columns
    if size % point_bytes:
        raise DataError(
            f"{path}: size {size} bytes is not a multiple of the point size "
            f"({point_columns} float32 = {point_bytes} bytes); truncated or wrong data.point_columns"
        )
    try:
        pts = np.fromfile(path, dtype=np.float32).reshape(-1, point_columns)
    except OSError as exc:  # permission denied, a directory named like a scan
        raise DataError(f"{path}: cannot read scan ({exc.strerror or exc})") from None
    finite = np.isfinite(pts[:, :3]).all(axis=1)
    n_bad = int(len(pts) - finite.sum())
    if finite.sum() == 0:
        raise DataError(f"{path}: scan has no finite points ({len(pts)} points read)")
    if n_bad:
        logger.warning("%s: dropped %d of %d points with NaN/inf coordinates", path, n_bad, len(pts))
        pts = pts[finite]
    big = np.abs(pts[:, :3]).max(axis=1) > MAX_POINT_COORD_M
    if big.any():
        i = int(np.argmax(big))
        raise DataError(f"{path}: point {i} has coordinate {float(np.abs(pts[i, :3]).max()):.3g} m, out of range "
                        f"(|x|, |y|, |z| <= {MAX_POINT_COORD_M:.0e} m); {int(big.sum())} such point(s)")
    return pts


def _file_kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device")):
        if test(mode):
            return name
    return "not a regular file"


ALLOW_SYMLINKS_ENV = "ACTIVELO_ALLOW_SYMLINKS"


def check_within_root(path: Path, root: Path) -> None:
    """A symlinked input must stay inside its dataset root, unless ACTIVELO_ALLOW_SYMLINKS=1."""
    if not path.is_symlink() or os.environ.get(ALLOW_SYMLINKS_ENV) == "1":
        return
    target, base = path.resolve(), root.resolve()
    if target != base and base not in target.parents:
        raise DataError(f"{path}: symlink to {target}, outside the dataset root {base}; copy the file in, "
                        f"or set {ALLOW_SYMLINKS_ENV}=1 to follow links out of the root")


def write_scan(root: str | Path, sequence_id: str, frame: int, points: np.ndarray) -> Path:
    """Write ``sequences/<id>/velodyne/NNNNNN.bin`` (float32, columns as given)."""
    path = Path(root) / "sequences" / sequence_id / "velodyne" / f"{int(frame):06d}.bin"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    np.ascontiguousarray(points, dtype=np.float32).tofile(tmp)
    os.replace(tmp, path)
    return path


def _atomic_write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    tmp.write_text(text)
    os.replace(tmp, path)


def format_poses(T: np.ndarray) -> str:
    rows = np.asarray(T)[:, :3, :].reshape(len(T), 12)
    return "".join(" ".join(f"{v:.9e}" for v in r) + "\n" for r in rows)


def write_poses_file(path: str | Path, T_cam: np.ndarray) -> Path:
    path = Path(path)
    _atomic_write_text(path, format_poses(T_cam))
    return path


def write_kitti_poses(path: str | Path, T_world_lidar: np.ndarray, Tr: np.ndarray | None = None) -> Path:
    """Write LiDAR-frame poses as a KITTI pose file in the camera-0 convention of the ground truth."""
    Tr = np.eye(4) if Tr is None else Tr
    return write_poses_file(path, lidar_to_cam(np.asarray(T_world_lidar), Tr))


def write_sequence_meta(
    root: str | Path,
    sequence_id: str,
    T_world_lidar: np.ndarray,
    times: np.ndarray | None = None,
    Tr: np.ndarray | None = None,
    rate_hz: float = 10.0,
) -> None:
    """Write ``poses/<id>.txt`` (camera frame via Tr), ``calib.txt`` and ``times.txt``."""
    root = Path(root)
    Tr = np.eye(4) if Tr is None else np.asarray(Tr, dtype=np.float64)
    n = len(T_world_lidar)
    if times is None:
        times = np.arange(n) / rate_hz
    if len(times) != n:
        raise DataError(f"sequence {sequence_id}: {len(times)} timestamps for {n} poses")
    seq_dir = root / "sequences" / sequence_id
    P = "P{i}: " + " ".join(["1 0 0 0 0 1 0 0 0 0 1 0"]) + "\n"
    calib = "".join(P.format(i=i) for i in range(4))
    calib += "Tr: " + " ".join(f"{v:.12e}" for v in Tr[:3, :].ravel()) + "\n"
    _atomic_write_text(seq_dir / "calib.txt", calib)
    _atomic_write_text(seq_dir / "times.txt", "".join(f"{t:.6e}\n" for t in times))
    write_kitti_poses(root / "poses" / f"{sequence_id}.txt", T_world_lidar, Tr)


# ---------------------------------------------------------------------------------------------
# a sequence on disk
# ---------------------------------------------------------------------------------------------
class KittiSequence:
    """Lazy view of one sequence in a KITTI-layout root."""

    def __init__(self, root: str | Path, sequence_id: str, point_columns: int = 4):
        self.root = Path(root)
        self.sequence_id = check_sequence_id(sequence_id, str(self.root))
        self.point_columns = int(point_columns)
        self.seq_dir = self.root / "sequences" / self.sequence_id
        self.velodyne_dir = self.seq_dir / "velodyne"
        self.poses_path = self.root / "poses" / f"{self.sequence_id}.txt"
        self.calib_path = self.seq_dir / "calib.txt"
        self.times_path = self.seq_dir / "times.txt"
        if not self.seq_dir.is_dir():
            raise DataError(f"{self.seq_dir}: sequence folder not found")

    def __repr__(self) -> str:
        return f"KittiSequence({str(self.root)!r}, {self.sequence_id!r})"

    @cached_property
    def Tr(self) -> np.ndarray:  # [4, 4] velodyne -> camera-0
        if not self.calib_path.is_file():
            raise DataError(f"{self.calib_path}: calib file missing (need 'Tr' to express poses in the LiDAR frame)")
        return load_calib_tr(self.calib_path)

    @cached_property
    def poses_cam(self) -> np.ndarray:  # [N, 4, 4]
        if not self.poses_path.is_file():
            raise DataError(f"{self.poses_path}: pose file missing for sequence {self.sequence_id}")
        return load_poses_file(self.poses_path)

    @cached_property
    def poses(self) -> np.ndarray:  # [N, 4, 4] T_world_lidar
        return cam_to_lidar(self.poses_cam, self.Tr)

    @cached_property
    def times(self) -> np.ndarray:  # [N]
        if not self.times_path.is_file():
            logger.warning("%s: no times.txt; assuming 10 Hz", self.seq_dir)
            return np.arange(self.n_frames) / 10.0
        return load_times(self.times_path)

    @property
    def n_poses(self) -> int:
        return len(self.poses_cam)

    @property
    def has_poses(self) -> bool:
        """Whether ``poses/<id>.txt`` exists (ground truth, or a pose topic an import wrote there)."""
        return self.poses_path.is_file()

    @property
    def n_frames(self) -> int:
        """Frames of the sequence: the poses where there are poses, else times.txt lines, else the
        last scan frame + 1."""
        if self.has_poses:
            return self.n_poses
        if self.times_path.is_file():
            return len(load_times(self.times_path))
        return int(self.scan_frames[-1]) + 1 if self.n_scans else 0

    def estimate_path(self, method: str) -> Path:
        """``poses_est/<method>/<id>.txt``: where ``activelo data trajectories`` writes an estimate."""
        return self.root / ESTIMATES_DIR / method / f"{self.sequence_id}.txt"

    def estimate_methods(self) -> list[str]:
        """Methods with an estimated trajectory of this sequence, sorted by name."""
        base = self.root / ESTIMATES_DIR
        if not base.is_dir():
            return []
        return sorted(p.name for p in base.iterdir() if (p / f"{self.sequence_id}.txt").is_file())

    def trajectory(self, source: str = "auto", method: str = "") -> tuple[np.ndarray, str]:
        """``(T_world_lidar [N, 4, 4], label)`` for trajectory features.

        ``source``: "gt" the pose file; "estimated" an estimate (``method``, or the only/first by
        name); "auto" the pose file where it exists, else an estimate. ``label`` is "gt" or
        "estimated:<method>". DataError naming the missing file(s) when there is none.
        """
        if source not in TRAJECTORY_SOURCES:
            raise DataError(f"trajectory source {source!r}: expected one of {list(TRAJECTORY_SOURCES)}")
        if source in ("auto", "gt") and self.has_poses:
            return self.poses, "gt"
        if source == "gt":
            _ = self.poses_cam  # raises, naming the pose file
        methods = [method] if method else self.estimate_methods()
        for m in methods:
            path = self.estimate_path(m)
            if path.is_file():
                return cam_to_lidar(load_poses_file(path), self.Tr), f"estimated:{m}"
        where = self.estimate_path(method or "<method>")
        gt = f"{self.poses_path} nor " if source == "auto" else ""
        raise DataError(f"sequence {self.sequence_id}: no trajectory: neither {gt}{where} exists "
                        "(estimate one with 'activelo data trajectories CATALOG --method kiss-icp')")

    @cached_property
    def scan_frames(self) -> np.ndarray:  # [M] sorted frame numbers with a NNNNNN.bin
        """Frames with a scan. Only ``NNNNNN.bin`` names count; two names of one frame (``1.bin``
        beside ``000001.bin``) are a DataError naming both; other ``.bin`` names are ignored with a warning."""
        if not self.velodyne_dir.is_dir():
            return np.zeros(0, dtype=np.int64)
        try:
            names = sorted(os.listdir(self.velodyne_dir))
        except OSError as exc:
            raise DataError(f"{self.velodyne_dir}: cannot list scans ({exc.strerror or exc})") from None
        by_frame: dict[int, str] = {}
        loose: list[tuple[str, int]] = []  # (file name, frame) of names that are not six digits
        self._unrecognised = [n for n in names if not _LOOSE_SCAN_RE.match(n)]  # abc.bin, 000004.BIN, notes.txt
        for name in names:
            m = _LOOSE_SCAN_RE.match(name)
            if not m:
                continue
            frame = int(m.group(1))
            if frame in by_frame:
                raise DataError(f"{self.velodyne_dir}: {by_frame[frame]} and {name} both name frame {frame}; keep one")
            by_frame[frame] = name
            if not _SCAN_RE.match(name):
                loose.append((name, frame))
        if loose:
            raise DataError(
                f"{self.velodyne_dir}: scan file name {loose[0][0]!r} is not NNNNNN.bin (six digits, e.g. "
                f"{loose[0][1]:06d}.bin); {len(loose)} such file(s); rename them"
            )
        return np.asarray(sorted(by_frame), dtype=np.int64)

    @property
    def n_scans(self) -> int:
        return len(self.scan_frames)

    def check_scans_have_poses(self) -> None:
        """DataError for a scan past the pose file (and for a missing pose file: ``n_poses`` raises)."""
        if self.n_scans and self.scan_frames[-1] >= self.n_poses:
            bad = self.scan_frames[self.scan_frames >= self.n_poses]
            raise DataError(
                f"{self.scan_path(int(bad[0]))}: frame {int(bad[0])} has no pose "
                f"({self.poses_path} has {self.n_poses} poses, frames 0..{self.n_poses - 1})"
            )

    def scan_path(self, frame: int) -> Path:
        return self.velodyne_dir / f"{int(frame):06d}.bin"

    def load_scan(self, frame: int) -> np.ndarray:
        """``[M, point_columns] float32`` finite points of one frame (a frame past the pose file
        is an error where there is a pose file; a sequence without one reads any scan)."""
        if self.has_poses and frame >= self.n_poses:
            raise DataError(f"{self.scan_path(frame)}: frame {frame} has no pose ({self.poses_path} has {self.n_poses} poses)")
        check_within_root(self.scan_path(frame), self.root)
        return read_scan(self.scan_path(frame), self.point_columns)

    @property
    def unrecognised_files(self) -> list[str]:
        """Names in the velodyne folder that are no scan name (``abc.bin``, ``000004.BIN``, notes)."""
        _ = self.scan_frames
        return list(self._unrecognised)

    def iter_scans(self, frames: Iterable[int] | None = None) -> Iterator[tuple[int, np.ndarray]]:
        for f in self.scan_frames if frames is None else frames:
            yield int(f), self.load_scan(int(f))

    def consecutive_scan_pairs(self, stride: int = 1) -> list[tuple[int, int]]:
        """Pairs ``(i, i+stride)`` whose two scans are both present."""
        present = set(int(f) for f in self.scan_frames)
        return [(int(f), int(f) + stride) for f in self.scan_frames if int(f) + stride in present]

    def trajectory_length_m(self) -> float:
        p = self.poses[:, :3, 3]
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


# ---------------------------------------------------------------------------------------------
# content fingerprint (cache keys)
# ---------------------------------------------------------------------------------------------
def sequence_fingerprint(root: str | Path, sequence_id: str) -> str:
    """Hash of (name, size, mtime) of every input file of a sequence: pose file, calib, times, scans.

    A cache keyed by it sees an edited, truncated, added or removed file (one ``stat`` per file;
    no content is read). Missing files count as missing, so creating one changes the key too.
    """
    root = Path(root)
    sid = check_sequence_id(sequence_id, str(root))
    h = hashlib.sha1()
    seq_dir = root / "sequences" / sid
    est = sorted((root / ESTIMATES_DIR).glob(f"*/{sid}.txt")) if (root / ESTIMATES_DIR).is_dir() else []
    for p in (root / "poses" / f"{sid}.txt", seq_dir / "calib.txt", seq_dir / "times.txt", *est):
        try:
            st = p.stat()
            name = p.name if p.parent.parent != root / ESTIMATES_DIR else f"{p.parent.name}/{p.name}"
            h.update(f"{name}:{st.st_size}:{st.st_mtime_ns};".encode())
        except OSError:
            h.update(f"{p.name}:-;".encode())
    try:
        with os.scandir(seq_dir / "velodyne") as it:
            entries = sorted((e.name, e.stat().st_size, e.stat().st_mtime_ns) for e in it if e.name.endswith(".bin"))
    except OSError:
        entries = []
    for name, size, mtime in entries:
        h.update(f"{name}:{size}:{mtime};".encode())
    return h.hexdigest()[:16]
