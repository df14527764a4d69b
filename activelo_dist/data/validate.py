"""Pool validation: find bad sequences before a run spends hours on them.

``validate_sequence`` checks one KITTI-layout sequence on disk and returns its problems (each
naming the file and what is wrong); ``quarantine`` runs it over a catalog and either sets the
bad sequences aside with a report (default) or fails at the first one (``strict``).

The checks read files with the same functions the loaders use (``kitti.read_scan``,
``load_poses_file``, ``load_calib_tr``, ``load_times``), so a problem reads exactly like the
error the run would have hit later.

What is a problem (the sequence is quarantined):
  missing sequence / velodyne folder, missing or malformed pose file (a line without 12
  numbers), missing calib or calib without ``Tr``, times.txt not strictly increasing or with a
  count different from the poses, a scan frame without a pose, a scan that is empty, truncated
  (size not a multiple of the point size) or has no finite point, fewer than two poses or scans,
  catalog counts that disagree with the files.
What is only a note (logged, the sequence stays): a scan with some NaN/inf points (the reader
drops them), a missing times.txt (the reader assumes 10 Hz).

Poses are needed only where they are used: a missing pose file is a problem with
``need_poses=True`` (the test split, which evaluation compares against) and fine otherwise (a pool
sequence: AIS and training read no pose; ITSS takes an estimate from ``data trajectories`` and
says so where there is none). Over a catalog, ``need_poses`` is ``split in ("test", "val")`` (the splits that are evaluated).
"""

from __future__ import annotations

import json
import logging
import os
import stat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import pyarrow as pa

from activelo_dist.data.catalog import validate_catalog
from activelo_dist.data.kitti import (
    KittiSequence,
    check_within_root,
    load_calib_tr,
    load_poses_file,
    load_times,
    read_scan,
)
from activelo_dist.data.outputs import temp_path
from activelo_dist.errors import DataError

logger = logging.getLogger(__name__)

ScanCheck = Literal["all", "sample", "none"]
SCAN_CHECKS = ("all", "sample", "none")
# Per-scan problems listed one by one up to this many; the rest are counted.
MAX_SCAN_PROBLEMS = 5


@dataclass
class SequenceReport:
    sequence_id: str
    root: str
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    n_poses: int | None = None  # None: the pose file is missing or unreadable
    n_scans: int | None = None  # None: the velodyne folder is missing

    @property
    def ok(self) -> bool:
        return not self.problems


def _sample_frames(frames: np.ndarray, k: int) -> np.ndarray:
    """First, last and evenly spaced frames in between: at most ``k``."""
    if len(frames) <= k:
        return frames
    idx = np.unique(np.linspace(0, len(frames) - 1, k).round().astype(int))
    return frames[idx]


def _check_scans(seq: KittiSequence, check_scans: ScanCheck, sample_size: int, rep: SequenceReport) -> None:
    """Sizes of every scan (a stat each, cheap); contents of every scan or of a sample."""
    frames = seq.scan_frames
    read = frames if check_scans == "all" else _sample_frames(frames, sample_size)
    read_set = set(int(f) for f in read)
    point_bytes = 4 * seq.point_columns
    scan_problems: list[str] = []
    for f in frames:
        path = seq.scan_path(int(f))
        try:
            st = path.stat()
            size = st.st_size
            check_within_root(path, seq.root)
        except OSError as exc:
            scan_problems.append(f"{path}: cannot read scan ({exc.strerror or exc})")
            continue
        except DataError as exc:  # a symlink out of the root
            scan_problems.append(str(exc))
            continue
        if not stat.S_ISREG(st.st_mode):  # the reader's own message (a FIFO, a device, a socket)
            try:
                read_scan(path, seq.point_columns)
            except DataError as exc:
                scan_problems.append(str(exc))
            continue
        if size == 0:
            scan_problems.append(f"{path}: empty scan file (0 bytes)")
            continue
        if size % point_bytes:
            try:  # the reader's own message (size, point size, hint at data.point_columns)
                read_scan(path, seq.point_columns)
            except DataError as exc:
                scan_problems.append(str(exc))
            continue
        if int(f) not in read_set:
            continue
        try:
            pts = read_scan(path, seq.point_columns)
        except DataError as exc:
            scan_problems.append(str(exc))
            continue
        n_total = size // point_bytes
        if len(pts) < n_total:
            rep.notes.append(f"{path}: {n_total - len(pts)} of {n_total} points are NaN/inf (dropped when read)")
    if seq.unrecognised_files:  # listed (notes), an error under --strict
        names = seq.unrecognised_files
        shown = ", ".join(names[:5]) + (f" and {len(names) - 5} more" if len(names) > 5 else "")
        rep.notes.append(f"{seq.velodyne_dir}: {len(names)} unrecognised file(s) not read as scans "
                         f"(scans are NNNNNN.bin): {shown}")
    rep.problems.extend(scan_problems[:MAX_SCAN_PROBLEMS])
    if len(scan_problems) > MAX_SCAN_PROBLEMS:
        rep.problems.append(
            f"{seq.velodyne_dir}: {len(scan_problems) - MAX_SCAN_PROBLEMS} more bad scans (not listed)"
        )


def check_sequence(
    root: str | Path,
    sequence_id: str,
    point_columns: int = 4,
    check_scans: ScanCheck = "all",
    sample_size: int = 8,
    need_poses: bool = True,
) -> SequenceReport:
    """Every check of one sequence: problems (quarantine it) and notes (keep it, but say so).

    ``need_poses=False``: a sequence without ``poses/<id>.txt`` is fine (its times are then checked
    against the scans); a pose file that exists is checked either way."""
    if check_scans not in SCAN_CHECKS:
        raise ValueError(f"check_scans must be one of {SCAN_CHECKS}, got {check_scans!r}")
    root = Path(root)
    rep = SequenceReport(str(sequence_id), str(root))
    try:
        seq = KittiSequence(root, sequence_id, point_columns)
    except DataError as exc:  # no sequences/<id>/ folder
        rep.problems.append(str(exc))
        return rep

    # poses: present, 12 numbers per line, finite
    n_poses: int | None = None
    if not seq.poses_path.is_file():
        if need_poses:
            rep.problems.append(f"{seq.poses_path}: pose file missing for sequence {sequence_id} "
                                "(a test sequence needs ground-truth poses)")
    else:
        try:
            n_poses = rep.n_poses = len(load_poses_file(seq.poses_path))
        except DataError as exc:
            rep.problems.append(str(exc))

    # calib: present, with Tr
    if not seq.calib_path.is_file():
        rep.problems.append(f"{seq.calib_path}: calib file missing (need 'Tr' to express poses in the LiDAR frame)")
    else:
        try:
            load_calib_tr(seq.calib_path)
        except DataError as exc:
            rep.problems.append(str(exc))

    # times: strictly increasing, one per pose
    t = None
    if not seq.times_path.is_file():
        rep.notes.append(f"{seq.times_path}: no times.txt (the reader assumes 10 Hz)")
    else:
        try:
            t = load_times(seq.times_path)
        except DataError as exc:
            rep.problems.append(str(exc))
        else:
            if n_poses is not None and len(t) != n_poses:
                rep.problems.append(
                    f"{seq.times_path}: {len(t)} timestamps for {n_poses} poses in {seq.poses_path} (expected one per pose)"
                )
            dt = np.diff(t)
            if len(dt) and not np.all(dt > 0):
                i = int(np.argmax(~(dt > 0)))
                rep.problems.append(
                    f"{seq.times_path}: timestamps not strictly increasing at line {i + 2} "
                    f"({t[i]:.6f} then {t[i + 1]:.6f})"
                )

    # scans: folder present, each frame has a pose, sizes and contents
    if not seq.velodyne_dir.is_dir():
        rep.problems.append(f"{seq.velodyne_dir}: velodyne folder missing (no scans for sequence {sequence_id})")
    else:
        try:  # frame names: only NNNNNN.bin, no two files for one frame
            frames = seq.scan_frames
        except DataError as exc:
            rep.problems.append(str(exc))
            return _log_notes(rep)
        rep.n_scans = len(frames)
        if n_poses is not None and len(frames) and frames[-1] >= n_poses:
            bad = frames[frames >= n_poses]
            rep.problems.append(
                f"{seq.scan_path(int(bad[0]))}: frame {int(bad[0])} has no pose "
                f"({seq.poses_path} has {n_poses} poses, frames 0..{n_poses - 1}; {len(bad)} scan(s) without a pose)"
            )
        if n_poses is None and t is not None and len(frames) and frames[-1] >= len(t):
            rep.problems.append(f"{seq.scan_path(int(frames[-1]))}: frame {int(frames[-1])} has no timestamp "
                                f"({seq.times_path} has {len(t)} lines)")
        if len(frames) < 2:
            rep.problems.append(
                f"{seq.velodyne_dir}: {len(frames)} scan(s); a sequence needs at least two frames for a frame pair"
            )
        if check_scans != "none":
            _check_scans(seq, check_scans, sample_size, rep)
    if n_poses is not None and n_poses < 2:
        rep.problems.append(f"{seq.poses_path}: {n_poses} pose(s); a sequence needs at least two frames")
    return _log_notes(rep)


def _log_notes(rep: SequenceReport) -> SequenceReport:
    for note in rep.notes:
        logger.warning("sequence %s: %s", rep.sequence_id, note)
    return rep


def validate_sequence(
    root: str | Path,
    sequence_id: str,
    point_columns: int = 4,
    check_scans: ScanCheck = "all",
    sample_size: int = 8,
) -> list[str]:
    """Problems of one sequence (empty list: usable). Notes are logged as warnings.

    ``check_scans``: "all" reads every scan; "sample" checks the size of every scan and reads
    ``sample_size`` of them (first, last, evenly spaced); "none" only lists the scans.
    """
    return check_sequence(root, sequence_id, point_columns, check_scans, sample_size).problems


def _catalog_mismatch(rep: SequenceReport, n_frames: int, n_scans: int) -> list[str]:
    """Catalog counts that disagree with the files (a stale catalog)."""
    out = []
    root = Path(rep.root)
    if rep.n_poses is not None and int(n_frames) != rep.n_poses:
        out.append(f"{root / 'poses' / (rep.sequence_id + '.txt')}: {rep.n_poses} poses but the catalog says "
                   f"n_frames={n_frames} (stale catalog?)")
    if rep.n_scans is not None and int(n_scans) != rep.n_scans:
        out.append(f"{root / 'sequences' / rep.sequence_id / 'velodyne'}: {rep.n_scans} scans but the catalog says "
                   f"n_scans={n_scans} (stale catalog?)")
    return out


def quarantine(
    catalog: pa.Table,
    strict: bool,
    point_columns: int = 4,
    check_scans: ScanCheck = "sample",
    sample_size: int = 8,
) -> tuple[pa.Table, list[dict]]:
    """Split a catalog into usable sequences and a report of the bad ones.

    Returns ``(catalog of the good sequences, [{sequence_id, root, reasons: [...]}, ...])``.
    ``strict=True`` raises DataError at the first bad sequence, naming it and the reason.
    Duplicate ids and schema errors raise DataError either way (``validate_catalog``).
    """
    catalog = validate_catalog(catalog, "catalog")
    ids = catalog.column("sequence_id").to_pylist()
    roots = catalog.column("root").to_pylist()
    n_frames = catalog.column("n_frames").to_pylist()
    n_scans = catalog.column("n_scans").to_pylist()
    splits = catalog.column("split").to_pylist()
    keep = np.ones(len(ids), dtype=bool)
    report: list[dict] = []
    for i, (sid, root) in enumerate(zip(ids, roots, strict=True)):
        rep = check_sequence(root, sid, point_columns, check_scans, sample_size, need_poses=splits[i] in ("test", "val"))
        rep.problems.extend(_catalog_mismatch(rep, n_frames[i], n_scans[i]))
        if rep.ok:
            continue
        if strict:
            more = f" (and {len(rep.problems) - 1} more problem(s))" if len(rep.problems) > 1 else ""
            raise DataError(
                f"sequence {sid} (root {root}) is not usable: {rep.problems[0]}{more}; "
                "fix it, remove it from the catalog, or set data.strict=false to quarantine bad sequences"
            )
        keep[i] = False
        report.append({"sequence_id": sid, "root": str(root), "reasons": list(rep.problems)})
    if report:
        logger.warning("quarantined %d of %d sequences: %s", len(report), len(ids),
                       ", ".join(r["sequence_id"] for r in report[:10]))
    return catalog.filter(pa.array(keep)), report


def write_quarantine_report(report: list[dict], path: str | Path) -> str:
    """The quarantine report as JSON (written atomically; ``s3://…`` paths through pyarrow.fs)."""
    text = json.dumps({"n_quarantined": len(report), "sequences": report}, indent=1)
    spath = str(path)
    if "://" in spath and not spath.startswith("file://"):
        from pyarrow import fs as pafs

        filesystem, p = pafs.FileSystem.from_uri(spath)
        filesystem.create_dir(p.rsplit("/", 1)[0], recursive=True)
        with filesystem.open_output_stream(p) as f:
            f.write(text.encode())
        return spath
    local = Path(spath.removeprefix("file://"))
    local.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(local)
    tmp.write_text(text)
    os.replace(tmp, local)
    return str(local)


def validate_catalog_sequences(
    catalog: pa.Table,
    point_columns: int = 4,
    check_scans: ScanCheck = "all",
    sample_size: int = 8,
    strict: bool = False,
    progress=None,
) -> dict:
    """Every per-sequence check over a catalog, nothing set aside: the report ``data validate`` prints.

    ``strict``: notes (NaN/inf points the reader would drop, a missing times.txt) count as problems.
    Returns ``{"n_sequences", "n_bad", "sequences": [{sequence_id, root, ok, problems, notes}, …]}``;
    ``progress(i, n, sequence_id)`` is called after each sequence when given.
    """
    ids = catalog.column("sequence_id").to_pylist()
    roots = catalog.column("root").to_pylist()
    n_frames = catalog.column("n_frames").to_pylist()
    n_scans = catalog.column("n_scans").to_pylist()
    splits = catalog.column("split").to_pylist()
    rows = []
    for i, (sid, root) in enumerate(zip(ids, roots, strict=True)):
        rep = check_sequence(root, sid, point_columns, check_scans, sample_size, need_poses=splits[i] in ("test", "val"))
        rep.problems.extend(_catalog_mismatch(rep, n_frames[i], n_scans[i]))
        problems = list(rep.problems) + (list(rep.notes) if strict else [])
        rows.append({"sequence_id": sid, "root": str(root), "ok": not problems, "problems": problems,
                     "notes": [] if strict else list(rep.notes)})
        if progress is not None:
            progress(i + 1, len(ids), sid)
    return {"n_sequences": len(rows), "n_bad": sum(not r["ok"] for r in rows), "strict": strict,
            "check_scans": check_scans, "sequences": rows}
