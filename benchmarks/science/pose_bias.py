"""Signed per-frame bias of predicted trajectories: what drift accumulates, axis by axis.

For each sequence of an ``activelo evaluate --poses-out DIR`` folder (``DIR/<seq>.txt`` predicted,
``DIR/gt/<seq>.txt`` the ground truth, KITTI pose files), the frame-to-frame error
``E_k = (G_k^-1 G_k+1)^-1 (P_k^-1 P_k+1)`` is split into its rotation vector (roll, pitch, yaw about
the sensor's x / y / z, mdeg) and translation (mm), and the script prints the mean (the bias, which
drift integrates: a constant pitch bias ``b`` rad per frame of ``d`` metres adds ~``b L / (2 d)`` to
t_rel over a segment of ``L`` metres) and the standard deviation (the noise) of each, plus the
error along the true motion as a share of it (``along``, negative where the motion shrinks).

    python benchmarks/science/pose_bias.py DIR [DIR ...]

Last line: one JSON object, ``<dir name>_<seq>_pitch_mdeg`` / ``_roll_mdeg`` / ``_yaw_mdeg`` /
``_along_pct`` (means) and ``_pitch_std_mdeg``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.append(str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness
import harness  # noqa: E402


def frame_errors(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """``(rotation vectors [K, 3] deg, translations [K, 3] m, along)`` of the frame-to-frame errors."""
    from scipy.spatial.transform import Rotation

    if pred.shape != gt.shape:
        raise ValueError(f"{len(pred)} predicted poses for {len(gt)} ground-truth poses")
    rp = np.linalg.inv(pred[:-1]) @ pred[1:]
    rg = np.linalg.inv(gt[:-1]) @ gt[1:]
    E = np.linalg.inv(rg) @ rp
    rot = np.degrees(Rotation.from_matrix(E[:, :3, :3]).as_rotvec())
    t = rg[:, :3, 3]
    along = float(((rp[:, :3, 3] - t) * t).sum() / max(float((t * t).sum()), 1e-12))
    return rot, E[:, :3, 3], along


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dirs", nargs="+", help="--poses-out folders of activelo evaluate")
    args = ap.parse_args()

    from activelo_dist.data.kitti import load_poses_file

    figures: dict[str, float] = {}
    print(f"{'poses':<16} {'sequence':<10} {'roll':>7} {'pitch':>7} {'yaw':>7} {'pitch sd':>9} {'along %':>8}"
          f" {'tx mm':>7} {'tz mm':>7}   (means per frame, mdeg unless noted)")
    for d in map(Path, args.dirs):
        files = sorted(p for p in d.glob("*.txt"))
        if not files:
            raise SystemExit(f"{d}: no <sequence>.txt pose files (an activelo evaluate --poses-out folder?)")
        for f in files:
            g = d / "gt" / f.name
            if not g.is_file():
                raise SystemExit(f"{g}: no ground truth beside {f}")
            try:
                rot, tr, along = frame_errors(load_poses_file(f), load_poses_file(g))
            except ValueError as e:
                raise SystemExit(f"{f}: {e}") from None
            m, sd = 1000 * rot.mean(0), 1000 * rot.std(0)
            print(f"{d.name:<16} {f.stem:<10} {m[0]:>7.2f} {m[1]:>7.2f} {m[2]:>7.2f} {sd[1]:>9.2f} {100 * along:>8.3f}"
                  f" {1000 * tr[:, 0].mean():>7.2f} {1000 * tr[:, 2].mean():>7.2f}")
            key = f"{d.name}_{f.stem}"
            figures.update({f"{key}_roll_mdeg": round(float(m[0]), 3), f"{key}_pitch_mdeg": round(float(m[1]), 3),
                            f"{key}_yaw_mdeg": round(float(m[2]), 3), f"{key}_pitch_std_mdeg": round(float(sd[1]), 3),
                            f"{key}_along_pct": round(100 * along, 4)})
    harness.report(figures)


if __name__ == "__main__":
    main()
