"""Where the loss minimum's pitch comes from: zero motion against motion, which points push it, and
what classical registration does on the same pairs.

The training loss's minimiser (``model/loss_minimum.py``, started at the truth) pitches by several
mdeg per frame pair, most in open scenes (docs/model.md "Loss"). This script takes sequences of the
``benchmark`` preset, strips the sensor's randomness (no range noise, dropout, threshold jitter or
azimuth jitter), the traffic and the snow (clear air), simulates the scans in memory (``--flat``: also no ground roughness
or grade) and, for ``--pairs`` consecutive frame pairs of each (target frame f, source frame f + 1,
the pool's convention):

- ``motion``: the loss minimiser's pitch error (mdeg, rotation about the sensor's lateral axis);
- ``zero``: the same with no motion: frame f scanned twice, the second time with the azimuth
  pattern turned by half a step, so the two scans sample the same surfaces at other points;
- per semantic label and side (in front of / behind the target sensor): each class's share of the
  pitch of one IRLS step from the true pose (the step is linear in the per-point terms, so the
  shares add up to the total);
- ``classical``: the pitch error of open3d point-to-plane ICP, point-to-point ICP and VGICP on the
  same raw scans, started at the true pose.

    python benchmarks/science/pitch_sources.py --sequences kitti01 kitti03 kitti04 --pairs 4

Last line: one JSON object (``motion_pitch_mdeg``, ``zero_pitch_mdeg``, ``step_pitch_<label>_<side>_mdeg``,
``<method>_pitch_mdeg``: means over the pairs).
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.append(str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness
import harness  # noqa: E402

LABEL_NAMES = {0: "unlabeled", 10: "car", 40: "road", 48: "sidewalk", 50: "building", 51: "fence", 70: "vegetation",
               71: "trunk", 72: "terrain", 80: "pole"}


def pitch_mdeg(T: np.ndarray, G: np.ndarray) -> float:
    """Signed rotation error of ``T`` against ``G`` about the sensor's lateral axis (y), mdeg."""
    from scipy.spatial.transform import Rotation

    return float(1000 * np.degrees(Rotation.from_matrix((np.linalg.inv(G) @ T)[:3, :3]).as_rotvec()[1]))


def step_shares(G: np.ndarray, src: dict, tgt: dict, src_labels: np.ndarray, lp) -> dict[tuple[str, str], float]:
    """Each (label, side) class's pitch (mdeg) in one IRLS step of the loss from ``G`` (``tgt`` with its tree)."""
    from activelo_dist.core.se3 import transform_points
    from activelo_dist.model.loss_minimum import irls_weights
    from activelo_dist.model.pairs import strided

    n = int(lp.loss_source_points) or len(src["dense_xyz"])
    pts = strided(src["dense_xyz"], n).astype(np.float64)
    lab = strided(src_labels, n)
    sp = strided(src["dense_planarity"], n).astype(np.float64)
    p = transform_points(G, pts)
    tq, tn, tpl = (tgt[k].astype(np.float64) for k in ("dense_xyz", "dense_normals", "dense_planarity"))
    d, i = tgt["tree"].query(p)
    r = ((p - tq[i]) * tn[i]).sum(1)
    w = irls_weights(r, d, lp.huber_delta_m, lp.max_corr_dist_m, tpl[i] if lp.planarity_weighted else None,
                     sp if lp.source_planarity_weighted else None, lp.redescend_scale_m)
    c = (w[:, None] * p).sum(0) / w.sum()
    J = np.concatenate([np.cross(p - c, tn[i]), tn[i]], 1)  # d r / d (omega, t)
    H = (J * w[:, None]).T @ J
    per_point = -(J * (w * r)[:, None]) @ np.linalg.inv(H).T  # each point's share of the Gauss-Newton step
    out: dict[tuple[str, str], float] = defaultdict(float)
    front = p[:, 0] > 0
    for k in np.unique(lab):
        for side, m in (("front", front), ("back", ~front)):
            out[(LABEL_NAMES.get(int(k), str(int(k))), side)] += 1000 * float(np.degrees(per_point[(lab == k) & m, 1].sum()))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sequences", nargs="+", default=["kitti01", "kitti03", "kitti04"],
                    help="sequence ids of the benchmark preset (default: two open KITTI replays and a suburban one)")
    ap.add_argument("--pairs", type=int, default=4, help="consecutive frame pairs per sequence")
    ap.add_argument("--flat", action="store_true", help="also no ground roughness and no grade")
    ap.add_argument("--no-classical", action="store_true", help="skip the classical registrations")
    ap.add_argument("--config", default=str(Path(__file__).resolve().parents[2] / "configs" / "benchmark.yaml"))
    ap.add_argument("--set", action="append", default=[], help="config override KEY=VALUE")
    args = ap.parse_args()

    from scipy.spatial import cKDTree

    from activelo_dist.config import LossParams, load_config
    from activelo_dist.data.baselines import VGICP, IcpPointToPlane, IcpPointToPoint
    from activelo_dist.data.preprocess import preprocess_params, preprocess_scan
    from activelo_dist.data.synth.generate import _rng, build_world
    from activelo_dist.data.synth.presets import build_preset, default_kitti_poses
    from activelo_dist.model.loss_minimum import loss_minimiser
    from activelo_dist.model.pairs import with_tree

    cfg = load_config(args.config, overrides=args.set)
    pp = preprocess_params(cfg.preprocessing).model_dump()
    pp["dense_max_points"] = max(int(pp.get("dense_max_points") or 0), 32768)
    lp = LossParams.of(cfg.train)
    specs = {s.sequence_id: s for s in build_preset("benchmark", 0, default_kitti_poses())}
    unknown = [s for s in args.sequences if s not in specs]
    if unknown:
        raise SystemExit(f"--sequences: {unknown} are not sequences of the benchmark preset")
    classical = {} if args.no_classical else {"icp_po2pl": IcpPointToPlane(), "icp_po2po": IcpPointToPoint(),
                                              "vgicp": VGICP()}
    res: dict[str, list[float]] = defaultdict(list)
    shares: dict[tuple[str, str], float] = defaultdict(float)
    n_pairs = 0
    for sid in args.sequences:
        s = specs[sid]
        sensor = s.sensor.model_copy(update=dict(range_noise_m=0.0, dropout=0.0, threshold_jitter=0.0,
                                                 azimuth_jitter=False))
        scene = s.scene.model_copy(update=dict(roughness_m=0.0, max_grade=0.0)) if args.flat else s.scene
        s = s.model_copy(update=dict(sensor=sensor, scene=scene, weather=type(s.weather)(),
                                     traffic=s.traffic.model_copy(update=dict(n_vehicles=0, n_pedestrians=0)),
                                     trajectory=s.trajectory.model_copy(update=dict(n_scans=args.pairs + 1))))
        w = build_world(s, nthreads=2)
        half = np.deg2rad(sensor.azimuth_res_deg) / 2

        def scan(T_world, phase, stream, frame, w=w):
            hits = w.lidar.cast([w.static_layer], T_world, phase, 2)
            return w.lidar.measure(hits, phase, w.snow, _rng(stream, "sensor", frame), _rng(stream, "weather", frame))

        for f in map(int, w.scan_frames[: args.pairs]):
            T_t, T_s = w.T_world_lidar[f], w.T_world_lidar[f + 1]
            pt, _ = scan(T_t, 0.0, 1, f)
            ps, ls = scan(T_s, 0.0, 2, f)
            pz, _ = scan(T_t, half, 2, f)  # zero motion, other azimuth phase
            tgt = with_tree(preprocess_scan(pt, **pp))
            src = preprocess_scan(ps, **pp)
            G = np.linalg.inv(T_t) @ T_s  # T_tgt_src: frame f + 1 into frame f
            res["motion"].append(pitch_mdeg(loss_minimiser(G, src, tgt, lp), G))
            res["zero"].append(pitch_mdeg(loss_minimiser(np.eye(4), preprocess_scan(pz, **pp), tgt, lp), np.eye(4)))
            src_labels = ls[cKDTree(ps[:, :3]).query(src["dense_xyz"])[1]]  # each voxel point: its nearest raw point's
            for k, v in step_shares(G, src, tgt, src_labels, lp).items():
                shares[k] += v
            for name, m in classical.items():
                T = m.align(m.prepare(ps[:, :3].astype(np.float64)), m.prepare(pt[:, :3].astype(np.float64)), G.copy())
                res[name].append(pitch_mdeg(T, G))
            n_pairs += 1
        print(f"{sid} ({s.scene.scene_type}): motion {np.mean(res['motion'][-args.pairs:]):+.2f} mdeg, "
              f"zero {np.mean(res['zero'][-args.pairs:]):+.2f} mdeg", file=sys.stderr, flush=True)

    figures: dict[str, float] = {"pairs_n": n_pairs}
    print(f"{'pitch error, mdeg':<34} {'mean':>8} {'median':>8} {'pairs > 0':>9}")
    for name, v in res.items():
        a = np.asarray(v)
        print(f"{name:<34} {a.mean():>+8.2f} {np.median(a):>+8.2f} {int((a > 0).sum()):>5}/{len(a)}")
        figures[f"{name}_pitch_mdeg"] = round(float(a.mean()), 3)
    total = sum(shares.values()) / n_pairs
    print(f"\none IRLS step from the truth: {total:+.2f} mdeg per pair, by class (the largest first)")
    for (lab, side), v in sorted(shares.items(), key=lambda kv: -abs(kv[1])):
        if abs(v / n_pairs) >= 0.05:
            print(f"  {lab:<12} {side:<6} {v / n_pairs:+8.2f}")
        figures[f"step_pitch_{lab}_{side}_mdeg"] = round(v / n_pairs, 3)
    figures["step_pitch_total_mdeg"] = round(total, 3)
    harness.report(figures)


if __name__ == "__main__":
    main()
