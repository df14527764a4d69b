"""Evaluation of an odometry (the net or a classical baseline) on catalog sequences.

Per sequence (one Ray task with 1 CPU, or in this process):

1. predict ``T_world_lidar`` of the scans present (first = identity): the net through
   ``model.infer.predict_sequence``, a baseline through ``data.baselines.run_baseline_sequence``;
2. write the prediction as a KITTI pose file (camera-0 frame via ``Tr``, like the ground truth)
   and the ground truth of the same frames beside it (``gt/<id>.txt``), so the KITTI devkit and
   evo read the pair as it is;
3. errors against the ground truth at the scan frames: KITTI drift over 100…800 m segments in the
   camera frame (what the devkit computes from those files), per-pair RPE in the LiDAR frame.

The driver pools the segments and pairs of each test group (as the devkit pools its result), and
the "Avg" row is the mean of the group values (the paper's Table I).
"""

from __future__ import annotations

import logging
import os
import re
import time
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np

from activelo_dist.config import Config
from activelo_dist.core.metrics import SequenceErrors, average_rows, sequence_errors, summarize
from activelo_dist.data.kitti import (
    KittiSequence,
    cam_to_lidar,
    lidar_to_cam,
    load_poses_file,
    write_kitti_poses,
    write_poses_file,
)
from activelo_dist.data.outputs import write_json
from activelo_dist.errors import ActiveLOError, ConfigError, DataError

logger = logging.getLogger(__name__)

METRIC_KEYS = ("t_rel", "r_rel", "rpe_t", "rpe_r")
_SAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def pose_file_name(sequence_id: str) -> str:
    """``<id>.txt`` with characters outside ``[A-Za-z0-9_.-]`` replaced (ids become file names)."""
    return _SAFE.sub("_", str(sequence_id)) + ".txt"


# ---------------------------------------------------------------------------------------------
# predictors: small frozen dataclasses (picklable, they travel to Ray workers)
# ---------------------------------------------------------------------------------------------
_MODEL_CACHE: dict[tuple, tuple] = {}


def _load_model(path: str):
    """One model per process and checkpoint file (Ray reuses worker processes)."""
    from activelo_dist.model.infer import load_checkpoint

    st = os.stat(path)
    key = (os.path.realpath(path), st.st_mtime_ns, st.st_size)
    if key not in _MODEL_CACHE:
        _MODEL_CACHE.clear()
        _MODEL_CACHE[key] = load_checkpoint(path)
    return _MODEL_CACHE[key]


@dataclass(frozen=True)
class Predictor(ABC):
    """Something that gives the poses of a sequence: a trained net, a classical baseline, pose files."""

    label: str
    point_columns: int = 4
    kind: ClassVar[str] = "base"

    @abstractmethod
    def predict(self, root: str, sequence_id: str) -> np.ndarray:
        """``T_world_lidar [n_scans, 4, 4]`` of one sequence."""

    def params(self) -> dict:
        """What the result JSON records of this predictor (every field but the label)."""
        return {k: v for k, v in asdict(self).items() if k != "label"}


@dataclass(frozen=True)
class CheckpointPredictor(Predictor):
    checkpoint: str = ""
    cache_root: str = ""
    preprocess: dict = field(default_factory=dict)
    batch_size: int = 8
    init: str = "constant_velocity"
    inference: str = "frame_to_frame"  # or "local_map" (model.local_map: each scan against a voxel map)
    local_map: dict = field(default_factory=dict)
    kind: ClassVar[str] = "checkpoint"

    def predict(self, root: str, sequence_id: str) -> np.ndarray:
        import torch

        if self.inference == "local_map":
            return self._predict_local_map(root, sequence_id)

        from activelo_dist.data.preprocess import PreprocessParams, ScanCache
        from activelo_dist.model.infer import predict_sequence

        torch.set_num_threads(1)
        model, meta = _load_model(self.checkpoint)
        # The net sees scans preprocessed as in training: the checkpoint's parameters win over the config's.
        params = PreprocessParams.from_dict(meta.get("preprocess") or self.preprocess)
        cache = ScanCache(self.cache_root or None, params, self.point_columns)
        return np.asarray(predict_sequence(model, meta, root, sequence_id, cache, batch_size=self.batch_size,
                                           point_columns=self.point_columns, init=self.init), dtype=np.float64)

    def predict_many(self, sequences: list[tuple[str, str]]) -> list[np.ndarray]:
        """``predict`` of each ``(root, sequence_id)``, the sequences in lockstep (same poses, bit for
        bit; ``model.infer.predict_sequences``)."""
        import torch

        from activelo_dist.data.preprocess import PreprocessParams, ScanCache
        from activelo_dist.model.infer import predict_sequences

        if self.inference == "local_map":  # scans one after another against the map: no lockstep batch
            return [self._predict_local_map(root, sid) for root, sid in sequences]
        torch.set_num_threads(1)
        model, meta = _load_model(self.checkpoint)
        params = PreprocessParams.from_dict(meta.get("preprocess") or self.preprocess)
        cache = ScanCache(self.cache_root or None, params, self.point_columns)
        out = predict_sequences(model, meta, sequences, cache, batch_size=self.batch_size,
                                point_columns=self.point_columns, init=self.init)
        return [np.asarray(T, dtype=np.float64) for T in out]

    def _predict_local_map(self, root: str, sequence_id: str) -> np.ndarray:
        import torch

        from activelo_dist.model.local_map import predict_sequence_local_map

        torch.set_num_threads(1)
        model, meta = _load_model(self.checkpoint)
        return predict_sequence_local_map(model, meta, root, sequence_id, self.local_map, self.cache_root or None,
                                          self.point_columns, base_preprocess=self.preprocess)


@dataclass(frozen=True)
class BaselinePredictor(Predictor):
    method: str = ""
    baseline_params: dict = field(default_factory=dict)
    kind: ClassVar[str] = "baseline"

    def predict(self, root: str, sequence_id: str) -> np.ndarray:
        from activelo_dist.data.baselines import run_baseline_sequence

        return run_baseline_sequence(self.method, self.baseline_params, root, sequence_id, self.point_columns)

    def params(self) -> dict:  # the JSON's historical key for the method's parameters
        d = super().params()
        d["params"] = d.pop("baseline_params")
        return d


@dataclass(frozen=True)
class FilesPredictor(Predictor):
    poses_dir: str = ""
    kind: ClassVar[str] = "files"

    def predict(self, root: str, sequence_id: str) -> np.ndarray:
        path = Path(self.poses_dir) / pose_file_name(sequence_id)
        return cam_to_lidar(load_poses_file(path), KittiSequence(root, sequence_id).Tr)


def checkpoint_predictor(cfg: Config, checkpoint: str | Path) -> CheckpointPredictor:
    from activelo_dist.data.preprocess import preprocess_params
    from activelo_dist.model.infer import verify_checkpoint

    path = Path(checkpoint).expanduser()
    if not path.exists():
        raise ConfigError(f"{path}: checkpoint not found")
    # checked once, up front (config, weights' shapes, a forward pass): a bad file fails here, not as every row FAILED
    verify_checkpoint(path)
    local_map = cfg.model.inference == "local_map"
    return CheckpointPredictor(
        label=f"net:{path.name}" + (":local_map" if local_map else ""), point_columns=cfg.data.point_columns, checkpoint=str(path.resolve()),
        cache_root=str(cfg.root_path() / "cache") if cfg.preprocessing.cache else "",
        preprocess=preprocess_params(cfg.preprocessing).model_dump(), batch_size=cfg.evaluation.batch_size,
        init=cfg.model.init, inference=cfg.model.inference,
        local_map=cfg.model.local_map.model_dump() if local_map else {},
    )


def baseline_predictor(cfg: Config, method: str) -> BaselinePredictor:
    from activelo_dist.data.baselines import baseline_params

    return BaselinePredictor(label=method, point_columns=cfg.data.point_columns, method=method,
                             baseline_params=baseline_params(method, cfg.baselines))


def files_predictor(cfg: Config, poses_dir: str | Path, label: str = "") -> FilesPredictor:
    """Existing KITTI pose files ``<poses_dir>/<id>.txt`` (camera frame, one pose per scan), e.g. the
    output of another odometry or of an earlier evaluation."""
    poses_dir = Path(poses_dir)
    if not poses_dir.is_dir():
        raise ConfigError(f"{poses_dir}: pose folder not found")
    return FilesPredictor(label=label or f"files:{poses_dir.name}", point_columns=cfg.data.point_columns,
                          poses_dir=str(poses_dir.resolve()))


def predict_poses(predictor: Predictor, root: str, sequence_id: str) -> np.ndarray:
    """``T_world_lidar [n_scans, 4, 4]`` of one sequence by the predictor."""
    return predictor.predict(root, sequence_id)


# ---------------------------------------------------------------------------------------------
# one sequence
# ---------------------------------------------------------------------------------------------
def evaluate_poses(seq: KittiSequence, T_pred_lidar: np.ndarray, lengths_m, step_frames: int) -> SequenceErrors:
    """Errors of a prediction of the scans of ``seq`` against its ground truth at those frames."""
    frames = seq.scan_frames
    T_pred_lidar = np.asarray(T_pred_lidar, dtype=np.float64)
    if T_pred_lidar.shape != (len(frames), 4, 4):
        raise DataError(f"sequence {seq.sequence_id}: prediction has shape {T_pred_lidar.shape}, expected "
                        f"({len(frames)}, 4, 4) (one pose per scan in {seq.velodyne_dir})")
    T_gt_cam = seq.poses_cam[frames]  # [n, 4, 4] as in the pose file
    T_pred_cam = lidar_to_cam(T_pred_lidar, seq.Tr)  # [n, 4, 4]
    return sequence_errors(T_gt_cam, T_pred_cam, tuple(lengths_m), step_frames,
                           T_gt_pairs=seq.poses[frames], T_est_pairs=T_pred_lidar)


def _checked_sequence(job: dict) -> KittiSequence:
    row, predictor = job["row"], job["predictor"]
    sid, root = str(row["sequence_id"]), str(row["root"])
    seq = KittiSequence(root, sid, predictor.point_columns)
    seq.check_scans_have_poses()
    if seq.n_scans < 2:
        raise DataError(f"{seq.velodyne_dir}: sequence {sid} has {seq.n_scans} scans, need at least 2")
    return seq


def evaluate_group(jobs: list[dict]) -> list[dict]:
    """``evaluate_one`` of each job; a net's sequences are predicted together, in lockstep
    (``CheckpointPredictor.predict_many``: the same poses, a fraction of the per-pair cost).

    A sequence that fails its checks is reported by ``evaluate_one`` as before; if the lockstep
    prediction itself fails, every sequence is evaluated on its own, so a failure is still
    attributed to its sequence. A row's ``seconds`` includes an equal share of the group's
    prediction time.
    """
    predictor = jobs[0]["predictor"] if jobs else None
    if len(jobs) < 2 or not isinstance(predictor, CheckpointPredictor):
        return [evaluate_one(j) for j in jobs]
    ok: list[int] = []
    seqs: list[KittiSequence] = []
    for i, j in enumerate(jobs):
        try:
            seqs.append(_checked_sequence(j))
            ok.append(i)
        except Exception:  # noqa: BLE001  evaluate_one reports it (or raises it in strict mode) below
            pass
    t0 = time.perf_counter()
    try:
        preds = predictor.predict_many([(str(jobs[i]["row"]["root"]), str(jobs[i]["row"]["sequence_id"])) for i in ok])
    except Exception as exc:  # noqa: BLE001  find the sequence that fails, one at a time
        logger.warning("lockstep prediction of %d sequences failed (%s: %s); evaluating them one by one",
                       len(ok), type(exc).__name__, " ".join(str(exc).split())[:200])
        return [evaluate_one(j) for j in jobs]
    share = (time.perf_counter() - t0) / max(1, len(ok))
    given = dict(zip(ok, zip(seqs, preds, strict=True), strict=True))
    return [evaluate_one(j, given[i], share) if i in given else evaluate_one(j) for i, j in enumerate(jobs)]


def evaluate_one(job: dict, given: tuple[KittiSequence, np.ndarray] | None = None, predict_seconds: float = 0.0) -> dict:
    """Check the sequence and predict (unless ``given``: the checked sequence and its prediction),
    write the pose files, compute errors. Plain in, plain out (a Ray task body)."""
    row, predictor = job["row"], job["predictor"]
    sid, root = str(row["sequence_id"]), str(row["root"])
    t0 = time.perf_counter()
    out = {"sequence_id": sid, "group": job["group"], "root": root,
           **{k: row[k] for k in ("domain", "weather", "split") if k in row}}
    try:
        if given is None:
            seq = _checked_sequence(job)
            T_pred = predict_poses(predictor, root, sid)
        else:
            seq, T_pred = given
        errs = evaluate_poses(seq, T_pred, job["lengths_m"], job["step_frames"])
        poses_dir = Path(job["poses_dir"])
        pred_path = write_kitti_poses(poses_dir / pose_file_name(sid), T_pred, seq.Tr)
        gt_path = write_poses_file(poses_dir / "gt" / pose_file_name(sid), seq.poses_cam[seq.scan_frames])
        out.update(errs.summary())
        out.update({"n_scans": int(seq.n_scans), "first_frame": int(seq.scan_frames[0]),
                    "pose_file": str(pred_path), "gt_pose_file": str(gt_path), "error": None})
        out["_errors"] = errs
    except Exception as exc:  # noqa: BLE001  one bad sequence (or a registration library's error) ends only its row
        if job.get("strict"):
            raise
        msg = str(exc) if isinstance(exc, ActiveLOError) else f"{type(exc).__name__}: {' '.join(str(exc).split())}"
        logger.warning("sequence %s: evaluation failed, left out of the pooled rows: %s", sid, msg)
        out.update({k: None for k in METRIC_KEYS})
        out.update({"n_segments": 0, "n_pairs": 0, "error": msg, "_errors": None})
    out["seconds"] = time.perf_counter() - t0 + predict_seconds
    return out


# ---------------------------------------------------------------------------------------------
# driver side
# ---------------------------------------------------------------------------------------------
def catalog_rows(catalog_path: str | Path, split: str | None) -> list[dict]:
    """Catalog rows of ``split`` (all rows when None), as plain dicts."""
    from activelo_dist.data.catalog import Catalog

    catalog = Catalog.read(catalog_path)
    return (catalog.split(split, required=True) if split else catalog).rows()


def _use_ray(cfg: Config, n: int) -> bool:
    mode = cfg.evaluation.parallel
    if mode == "local":
        return False
    if mode == "ray":
        return True
    import ray

    return ray.is_initialized() or n >= cfg.evaluation.ray_min_sequences


def lockstep_groups(jobs: list[dict], n_slots: int, max_per_group: int) -> list[list[int]]:
    """Job indices in groups predicted together: at least ``n_slots`` groups (parallel tasks) and
    at most ``max_per_group`` sequences each, balanced by scan count (longest first onto the
    lightest group), each group in catalog order. ``max_per_group=1``: one sequence per group."""
    n = len(jobs)
    if n == 0:
        return []
    k = min(n, max(int(n_slots), -(-n // max(1, int(max_per_group)))))
    size = [int(j["row"].get("n_scans") or 0) for j in jobs]
    groups: list[list[int]] = [[] for _ in range(k)]
    load = [0] * k
    for i in sorted(range(n), key=lambda i: -size[i]):
        g = min((g for g in range(k) if len(groups[g]) < max_per_group), key=lambda g: (load[g], g), default=None)
        if g is None:  # every group full: cannot happen with k >= ceil(n / max_per_group)
            g = min(range(k), key=lambda g: (load[g], g))
        groups[g].append(i)
        load[g] += max(1, size[i])
    return sorted((sorted(g) for g in groups if g), key=lambda g: g[0])


def _run_jobs(cfg: Config, jobs: list[dict], use_ray: bool) -> list[dict]:
    per_group = cfg.evaluation.lockstep_sequences
    if not use_ray:
        results: list[dict | None] = [None] * len(jobs)
        for g in lockstep_groups(jobs, 1, per_group):
            for i, res in zip(g, evaluate_group([jobs[i] for i in g]), strict=True):
                results[i] = res
        return results  # type: ignore[return-value]
    import ray

    from activelo_dist.pipeline.ray_utils import init_ray

    init_ray(cfg.ray)
    slots = max(1, int(ray.cluster_resources().get("CPU", 1) // cfg.evaluation.cpus_per_sequence))
    groups = lockstep_groups(jobs, slots, per_group)
    task = ray.remote(num_cpus=cfg.evaluation.cpus_per_sequence, max_retries=1)(evaluate_group)
    refs = [task.remote([jobs[i] for i in g]) for g in groups]
    index = {r: k for k, r in enumerate(refs)}
    results = [None] * len(jobs)
    pending = list(refs)
    done_n = 0
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        for ref in done:
            for i, res in zip(groups[index[ref]], ray.get(ref), strict=True):
                results[i] = res
                done_n += 1
                logger.info("evaluated %s (%d/%d) in %.1f s", res["sequence_id"], done_n, len(jobs), res["seconds"])
    return results  # type: ignore[return-value]


def evaluate_predictor(cfg: Config, predictor: Predictor, catalog_path: str | Path, split: str | None = "test",
                       out_dir: str | Path | None = None, poses_dir: str | Path | None = None) -> dict:
    """Evaluate ``predictor`` on the catalog's ``split`` (all sequences when None).

    Writes the predicted pose files to ``poses_dir`` (default ``<out_dir>/poses``, ``out_dir``
    defaulting to ``<storage.root>/evaluation/<label>``); with ``out_dir`` given, also
    ``evaluation.json`` and, if ``evaluation.plots``, ``plots/<id>.png`` there.
    """
    ev = cfg.evaluation
    rows = catalog_rows(catalog_path, split)
    label = predictor.label
    write_outputs = out_dir is not None
    out_dir = Path(out_dir) if out_dir is not None else cfg.root_path() / "evaluation" / _SAFE.sub("_", label)
    poses_dir = Path(poses_dir) if poses_dir is not None else out_dir / "poses"
    jobs = [{"row": r, "predictor": predictor, "group": r.get("group") or r.get("split") or "all",
             "lengths_m": list(ev.segment_lengths_m), "step_frames": ev.step_frames,
             "poses_dir": str(poses_dir), "strict": cfg.data.strict} for r in rows]
    use_ray = _use_ray(cfg, len(jobs))
    logger.info("evaluating %s on %d sequences (%s)", label, len(jobs), "Ray tasks" if use_ray else "in process")
    t0 = time.perf_counter()
    seq_results = _run_jobs(cfg, jobs, use_ray)
    result = assemble_result(seq_results, predictor, catalog_path, split, ev, poses_dir)
    result["wall_s"] = time.perf_counter() - t0
    if write_outputs:
        write_result(result, out_dir / "evaluation.json")
        if ev.plots:
            result["plots"] = [str(p) for p in plot_trajectories(result, out_dir / "plots")]
            write_result(result, out_dir / "evaluation.json")
    return result


def assemble_result(seq_results: list[dict], predictor: Predictor, catalog_path, split, ev, poses_dir) -> dict:
    """Per-sequence rows → JSON-ready result with pooled group rows and the Avg row."""
    by_group: dict[str, list[dict]] = {}
    for r in seq_results:
        by_group.setdefault(r["group"], []).append(r)
    groups: dict[str, dict] = {}
    for g in sorted(by_group):
        ok = [r for r in by_group[g] if r["_errors"] is not None]
        row = summarize([r["_errors"] for r in ok])
        row.update({"n_sequences": len(ok), "n_failed": len(by_group[g]) - len(ok),
                    "sequences": [r["sequence_id"] for r in by_group[g]]})
        groups[g] = row
    sequences = {}
    for r in seq_results:
        sequences[r["sequence_id"]] = {k: v for k, v in r.items() if not k.startswith("_")}
    return {
        "method": predictor.label,
        "kind": predictor.kind,
        "params": predictor.params(),
        "catalog": str(catalog_path),
        "split": split,
        "lengths_m": list(ev.segment_lengths_m),
        "step_frames": ev.step_frames,
        "frames": {"drift": "camera-0 frame of the KITTI pose files (as the devkit)", "rpe": "LiDAR frame"},
        "units": {"t_rel": "%", "r_rel": "deg/100m", "rpe_t": "m", "rpe_r": "deg"},
        "poses_dir": str(poses_dir),
        "sequences": sequences,
        "groups": groups,
        "avg": average_rows(list(groups.values()), METRIC_KEYS),
        "n_failed": sum(1 for r in seq_results if r["_errors"] is None),
    }


def evaluate_checkpoint(cfg: Config, checkpoint: str | Path, catalog_path: str | Path, split: str | None = "test",
                        out_dir: str | Path | None = None, poses_dir: str | Path | None = None) -> dict:
    """Evaluate a trained net (see ``evaluate_predictor`` for outputs)."""
    return evaluate_predictor(cfg, checkpoint_predictor(cfg, checkpoint), catalog_path, split, out_dir, poses_dir)


def evaluate_baseline(cfg: Config, method: str, catalog_path: str | Path, split: str | None = None,
                      out_dir: str | Path | None = None, poses_dir: str | Path | None = None) -> dict:
    """Evaluate a classical baseline (``data.baselines.BASELINES``) the same way."""
    return evaluate_predictor(cfg, baseline_predictor(cfg, method), catalog_path, split, out_dir, poses_dir)


def write_result(result: dict, path: str | Path, command: str = "activelo evaluate") -> Path:
    """The result JSON, atomically, stamped with ``command``; inf/NaN metrics become null."""
    return write_json(path, result, command)


# ---------------------------------------------------------------------------------------------
# table and plots
# ---------------------------------------------------------------------------------------------
def _fmt(v, nd: int = 2) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def render_table(result: dict) -> str:
    """Per group: rows = sequences, then the pooled group row; at the end the group rows and Avg."""
    head = f"{'':<24}{'t_rel[%]':>10}{'r_rel[°/100m]':>15}{'pairs':>8}{'RPE_t[m]':>10}{'RPE_r[°]':>10}"

    def line(name, r):
        return (f"{name[:24]:<24}{_fmt(r.get('t_rel')):>10}{_fmt(r.get('r_rel')):>15}{r.get('n_pairs', 0):>8d}"
                f"{_fmt(r.get('rpe_t'), 3):>10}{_fmt(r.get('rpe_r'), 3):>10}")

    out = [f"{result['method']} on {result['catalog']} (split: {result['split'] or 'all'})"]
    for g, grow in result["groups"].items():
        out += ["", f"group {g}", head]
        for sid in grow["sequences"]:
            s = result["sequences"][sid]
            out.append(line(sid, s) + ("  FAILED: " + s["error"][:60] if s.get("error") else ""))
        out.append(line(f"[{g}]", grow))
    out += ["", "groups", head]
    for g, grow in result["groups"].items():
        out.append(line(g, grow))
    avg = dict(result["avg"])
    avg["n_pairs"] = sum(g["n_pairs"] for g in result["groups"].values())
    out.append(line("Avg", avg))
    return "\n".join(out)


def _poses_from_result(result: dict) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    out = {}
    for sid, s in result["sequences"].items():
        if s.get("error") or not s.get("pose_file"):
            continue
        Tr = KittiSequence(s["root"], sid).Tr
        out[sid] = (cam_to_lidar(load_poses_file(s["gt_pose_file"]), Tr), cam_to_lidar(load_poses_file(s["pose_file"]), Tr))
    return out


def plot_trajectories(result_or_poses: dict, out_dir: str | Path) -> list[Path]:
    """Top-down (LiDAR-frame x-y) plots of prediction vs ground truth, one PNG per sequence.

    ``result_or_poses``: an evaluation result (pose files are read back) or a mapping
    ``{sequence_id: (T_gt_lidar [n,4,4], T_pred_lidar [n,4,4])}``. The prediction is anchored at
    the first ground-truth pose.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    poses = _poses_from_result(result_or_poses) if "sequences" in result_or_poses else result_or_poses
    title = result_or_poses.get("method", "") if "sequences" in result_or_poses else ""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for sid, (T_gt, T_pred) in poses.items():
        T_gt, T_pred = np.asarray(T_gt), np.asarray(T_pred)
        T_anchored = T_gt[0] @ np.linalg.inv(T_pred[0]) @ T_pred
        fig, ax = plt.subplots(figsize=(5, 5), dpi=100)
        ax.plot(T_gt[:, 0, 3], T_gt[:, 1, 3], "k-", lw=1.5, label="ground truth")
        ax.plot(T_anchored[:, 0, 3], T_anchored[:, 1, 3], "r--", lw=1.2, label=title or "prediction")
        ax.plot(T_gt[0, 0, 3], T_gt[0, 1, 3], "ko", ms=4)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(f"{sid}")
        ax.legend(loc="best", fontsize=8)
        ax.grid(True, alpha=0.3)
        p = out_dir / (pose_file_name(sid)[:-4] + ".png")
        fig.savefig(p, bbox_inches="tight")
        plt.close(fig)
        paths.append(p)
    return paths
