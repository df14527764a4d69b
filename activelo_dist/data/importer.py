"""A recorded drive → KITTI-layout sequences (what every other command reads).

``import_source(path, out_root, options)`` reads one source (``data.drives``) and writes, per
sequence::

    <out>/sequences/<id>/velodyne/NNNNNN.bin   float32 x y z intensity (the source's values)
    <out>/sequences/<id>/times.txt             header stamps, seconds since the sequence's first scan
    <out>/sequences/<id>/calib.txt             identity Tr (points and poses are in the sensor frame)
    <out>/sequences/<id>/import.json           source, topic, first stamp (ns), split/domain/weather,
                                               pose_source; written last
    <out>/poses/<id>.txt                       only with --pose-topic (pose_source = topic)

Nothing half-written is ever where a reader looks: a sequence is written into
``<out>/.partial/`` and renamed into ``sequences/`` once complete (its pose file first). A source
that fails part-way (a truncated bag, a bad message) keeps the sequences it completed and says
so; ``<out>/.import/<stem>.json`` (written only when a source is done) lets a re-run skip it.

Sequence ids come from the file or folder name (characters a sequence id may not hold become
``_``), with ``-NNN`` per segment when ``segment_s`` / ``segment_frames`` cut a long drive.
Pose-topic poses are interpolated on SE(3) at the scan stamps and expressed relative to the
sequence's first scan; the topic's child frame is taken as the LiDAR frame (no extrinsic is
applied); scans outside the topic's time span are dropped (counted in the summary).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from activelo_dist.core.se3 import interpolate_poses, se3_inverse
from activelo_dist.data.catalog import IMPORT_META, SPLITS, make_catalog, sequence_row_from_disk
from activelo_dist.data.drives import DriveSource, open_source
from activelo_dist.data.kitti import check_sequence_id, write_kitti_poses
from activelo_dist.errors import DataError

logger = logging.getLogger(__name__)

PARTIAL_DIR = ".partial"
MARKER_DIR = ".import"
_CALIB = "".join(f"P{i}: 1 0 0 0 0 1 0 0 0 0 1 0\n" for i in range(4)) + "Tr: 1 0 0 0 0 1 0 0 0 0 1 0\n"


@dataclass(frozen=True)
class ImportOptions:
    topic: str = ""  # PointCloud2 topic ("" = the bag's only one)
    pose_topic: str = ""  # Odometry / PoseStamped / TransformStamped topic ("" = no poses)
    segment_s: float = 0.0  # cut a sequence every this many seconds (0 = off)
    segment_frames: int = 0  # cut a sequence every this many scans (0 = off)
    min_frames: int = 2  # shorter (last) segments are dropped
    split: str = "pool"
    domain: str = "general"
    weather: str = "clear"
    rate_hz: float = 10.0  # folder sources without times: frame / rate_hz

    def __post_init__(self):
        if self.split not in SPLITS:
            raise DataError(f"--split {self.split!r}: expected one of {list(SPLITS)}")
        if self.segment_s < 0 or self.segment_frames < 0:
            raise DataError("--segment-s and --segment-frames must be >= 0")
        if self.segment_s and self.segment_frames:
            raise DataError("give --segment-s or --segment-frames, not both")

    @property
    def segmenting(self) -> bool:
        return bool(self.segment_s or self.segment_frames)

    def key(self) -> str:
        """What determines the files written (a re-run with other options imports again)."""
        return hashlib.sha1(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:12]


@dataclass
class ImportSummary:
    source: str
    kind: str = ""
    status: str = "imported"  # imported | skipped | failed
    sequences: list[str] = field(default_factory=list)
    n_scans: int = 0
    n_dropped: int = 0  # scans outside the pose topic's span, or in a too-short last segment
    topic: str = ""
    pose_source: str = "none"
    error: str = ""
    seconds: float = 0.0

    def line(self) -> str:
        """One line per source, what the CLI prints."""
        seqs = (f"{self.sequences[0]}..{self.sequences[-1]}" if len(self.sequences) > 2
                else ", ".join(self.sequences) or "none")
        if self.status == "skipped":
            return f"{self.source}: skipped, already imported ({len(self.sequences)} sequence(s): {seqs})"
        if self.status == "failed":
            kept = f"; kept {len(self.sequences)} complete sequence(s): {seqs}" if self.sequences else "; nothing kept"
            return f"{self.error}{kept}"
        drop = f", {self.n_dropped} scan(s) dropped" if self.n_dropped else ""
        return (f"{self.source}: {self.n_scans} scans -> {len(self.sequences)} sequence(s) ({seqs}), "
                f"topic {self.topic or '-'}, poses {self.pose_source}{drop}, {self.seconds:.1f} s")


def sequence_stem(source: DriveSource) -> str:
    """The sequence id stem of a source: its name with disallowed characters replaced by ``_``."""
    stem = re.sub(r"[^A-Za-z0-9_.+-]", "_", source.name).strip("._-+") or "drive"
    if not stem[0].isalnum():
        stem = "s" + stem
    return check_sequence_id(stem[:120], str(source.path))


def check_paths(sources: list[Path], out_root: Path) -> None:
    """``--out`` must be no input, inside none and hold none (one line naming both)."""
    out = out_root.resolve()
    for s in sources:
        src = Path(s).resolve()
        if out == src or src in out.parents or out in src.parents:
            raise DataError(f"--out {out_root}: is or overlaps the input {s}; write the import somewhere else")


def _fingerprint(path: Path) -> str:
    h = hashlib.sha1()
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    for p in files:
        st = p.stat()
        h.update(f"{p.relative_to(path) if p != path else p.name}:{st.st_size}:{st.st_mtime_ns};".encode())
    return h.hexdigest()[:16]


def _atomic_json(path: Path, obj: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, path)


class _SegmentWriter:
    """One sequence being written into ``<out>/.partial/``; ``finish`` moves it into place."""

    def __init__(self, out_root: Path, sequence_id: str):
        self.out_root, self.sid = out_root, sequence_id
        self.tmp = out_root / PARTIAL_DIR / f"{sequence_id}.{os.getpid()}"
        if self.tmp.exists():
            shutil.rmtree(self.tmp)
        (self.tmp / "velodyne").mkdir(parents=True)
        self.stamps: list[int] = []

    def add(self, stamp: int, points: np.ndarray) -> None:
        np.ascontiguousarray(points, dtype=np.float32).tofile(self.tmp / "velodyne" / f"{len(self.stamps):06d}.bin")
        self.stamps.append(int(stamp))

    def discard(self) -> None:
        shutil.rmtree(self.tmp, ignore_errors=True)

    def finish(self, meta: dict, T_world_sensor: np.ndarray | None) -> None:
        t0 = self.stamps[0]
        (self.tmp / "times.txt").write_text("".join(f"{(t - t0) * 1e-9:.9f}\n" for t in self.stamps))
        (self.tmp / "calib.txt").write_text(_CALIB)
        (self.tmp / IMPORT_META).write_text(json.dumps({**meta, "sequence_id": self.sid, "first_stamp_ns": t0,
                                                        "n_scans": len(self.stamps)}, indent=1))
        poses = self.out_root / "poses" / f"{self.sid}.txt"
        if T_world_sensor is not None:  # relative to the first scan, identity Tr: KITTI convention
            write_kitti_poses(poses, se3_inverse(T_world_sensor[0]) @ T_world_sensor)
        else:
            poses.unlink(missing_ok=True)  # a stale pose file of an earlier import with --pose-topic
        dest = self.out_root / "sequences" / self.sid
        dest.parent.mkdir(parents=True, exist_ok=True)
        old = None
        if dest.exists():  # a re-import: move the old one aside, then swap
            old = self.out_root / PARTIAL_DIR / f"{self.sid}.old.{os.getpid()}"
            os.replace(dest, old)
        os.replace(self.tmp, dest)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)


def _marker_path(out_root: Path, stem: str) -> Path:
    return out_root / MARKER_DIR / f"{stem}.json"


def is_complete(out_root: Path, stem: str, source: Path, options: ImportOptions) -> list[str] | None:
    """The sequences of an earlier complete import of this source with these options, else None."""
    path = _marker_path(out_root, stem)
    if not path.is_file():
        return None
    try:
        m = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if m.get("source") != str(source.resolve()) or m.get("options") != options.key() or \
            m.get("fingerprint") != _fingerprint(source):
        return None
    seqs = list(m.get("sequences", []))
    if all((out_root / "sequences" / s / IMPORT_META).is_file() for s in seqs):
        return seqs
    return None


def import_source(path: str | Path, out_root: str | Path, options: ImportOptions | None = None,
                  stem: str | None = None) -> ImportSummary:
    """Import one source; never raises for bad data (the summary says ``failed`` and why)."""
    options = options or ImportOptions()
    path, out_root = Path(path), Path(out_root)
    t_start = time.perf_counter()
    summary = ImportSummary(source=str(path))
    writer: _SegmentWriter | None = None
    try:
        src = open_source(path, options.rate_hz)
        summary.kind = src.kind
        stem = stem or sequence_stem(src)
        done = is_complete(out_root, stem, path, options)
        if done is not None:
            summary.status, summary.sequences = "skipped", done
            return summary
        topic = src.resolve_topic(options.topic or None)
        summary.topic = topic
        pose_t = pose_T = None
        if options.pose_topic:
            pose_t, pose_T = src.poses(options.pose_topic)
            if np.any(np.diff(pose_t) <= 0):
                i = int(np.argmax(np.diff(pose_t) <= 0))
                raise DataError(f"{path}: pose topic {options.pose_topic} stamps not increasing at message {i + 1} "
                                f"({pose_t[i]} then {pose_t[i + 1]} ns)")
            summary.pose_source = "topic"
        meta = {"source": str(path.resolve()), "kind": src.kind, "topic": topic, "pose_topic": options.pose_topic,
                "pose_source": summary.pose_source, "split": options.split, "domain": options.domain,
                "weather": options.weather}
        seg_index, seg_start = 0, 0
        last: int | None = None

        def close() -> None:
            nonlocal writer
            if writer is None:
                return
            w, writer = writer, None
            if len(w.stamps) < options.min_frames:
                summary.n_dropped += len(w.stamps)
                w.discard()
                return
            T = None
            if pose_t is not None and pose_T is not None:
                base = int(pose_t[0])  # ns since the first pose: exact in float64
                T = interpolate_poses((pose_t - base).astype(np.float64), pose_T,
                                      (np.asarray(w.stamps, dtype=np.int64) - base).astype(np.float64))
            w.finish(meta, T)
            summary.sequences.append(w.sid)

        for k, (stamp, pts) in enumerate(src.scans(topic)):
            if last is not None and stamp <= last:
                raise DataError(f"{path}: scan {k} header stamp {stamp} ns is not after scan {k - 1}'s ({last} ns); "
                                "stamps must increase (duplicate or reordered messages)")
            last = stamp
            summary.n_scans += 1
            if pose_t is not None and not (pose_t[0] <= stamp <= pose_t[-1]):
                summary.n_dropped += 1  # no pose to interpolate from
                continue
            if writer is not None and options.segment_s and stamp - seg_start >= options.segment_s * 1e9:
                close()
            if writer is None:
                sid = f"{stem}-{seg_index:03d}" if options.segmenting else stem
                writer = _SegmentWriter(out_root, sid)
                seg_index, seg_start = seg_index + 1, stamp
            writer.add(stamp, pts)
            if options.segment_frames and len(writer.stamps) >= options.segment_frames:
                close()  # complete now: kept even if the bag breaks at the next message
        close()
        if not summary.sequences:
            raise DataError(f"{path}: no sequence of at least {options.min_frames} scans on topic {topic}")
        _atomic_json(_marker_path(out_root, stem), {"source": str(path.resolve()), "options": options.key(),
                                                    "fingerprint": _fingerprint(path), "sequences": summary.sequences})
    except DataError as exc:
        if writer is not None:
            writer.discard()
        summary.status, summary.error = "failed", str(exc)
    except OSError as exc:
        if writer is not None:
            writer.discard()
        summary.status, summary.error = "failed", f"{path}: {exc.strerror or exc}"
    summary.seconds = time.perf_counter() - t_start
    return summary


def imported_catalog(out_root: str | Path, point_columns: int = 4):
    """The catalog of every imported sequence under ``out_root`` (split, domain and weather as
    recorded at import; ``pose_source`` topic or none)."""
    out_root = Path(out_root)
    seq_root = out_root / "sequences"
    ids = sorted(p.name for p in seq_root.iterdir() if (p / IMPORT_META).is_file()) if seq_root.is_dir() else []
    if not ids:
        raise DataError(f"{out_root}: no imported sequence")
    rows = []
    for sid in ids:
        m = json.loads((seq_root / sid / IMPORT_META).read_text())
        rows.append(sequence_row_from_disk(out_root, sid, point_columns, split=m.get("split", "pool"),
                                           domain=m.get("domain", "general"), weather=m.get("weather", "clear")))
    return make_catalog(rows)
