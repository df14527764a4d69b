"""PNG previews of scans in a KITTI-layout root: top-down view and range image (matplotlib, Agg).

Works for any KITTI-layout sequence; synthetic ones (with labels/ and synth.json) are coloured by
class (falling snow cyan, moving objects red/orange) and their range image uses the sensor's
own beam layout.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from activelo_dist.errors import DataError

logger = logging.getLogger(__name__)

# label id -> (name, RGB)
_CLASS_COLOURS = {
    40: ("road", (0.45, 0.45, 0.45)), 48: ("sidewalk", (0.65, 0.55, 0.65)), 72: ("terrain", (0.55, 0.7, 0.35)),
    50: ("building", (0.95, 0.75, 0.3)), 51: ("fence", (0.75, 0.55, 0.35)), 70: ("vegetation", (0.1, 0.6, 0.1)),
    71: ("trunk", (0.45, 0.3, 0.1)), 80: ("pole", (0.9, 0.9, 0.1)), 10: ("parked car", (0.3, 0.4, 0.95)),
    252: ("moving car", (0.95, 0.1, 0.1)), 254: ("moving person", (1.0, 0.5, 0.0)), 258: ("moving truck", (0.8, 0.0, 0.4)),
    110: ("falling snow", (0.0, 0.85, 0.95)),
}


def _spherical(points: np.ndarray, fov: tuple[float, float], n_rows: int, n_cols: int) -> np.ndarray:
    """Range image ``[n_rows, n_cols]`` (nan = no return), row 0 = top beam."""
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    r = np.linalg.norm(points[:, :3], axis=1)
    elev = np.degrees(np.arcsin(np.clip(z / np.maximum(r, 1e-9), -1, 1)))
    az = np.arctan2(y, x)
    lo, hi = fov
    row = np.round((hi - elev) / max(hi - lo, 1e-6) * (n_rows - 1)).astype(int)
    col = np.round((np.pi - az) / (2 * np.pi) * n_cols).astype(int) % n_cols
    ok = (row >= 0) & (row < n_rows)
    img = np.full((n_rows, n_cols), np.nan)
    order = np.argsort(-r[ok])  # nearest written last
    img[row[ok][order], col[ok][order]] = r[ok][order]
    return img


def render_preview(root: str | Path, sequence_id: str, frames: list[int] | None, out_dir: str | Path,
                   point_columns: int = 4, extent_m: float = 50.0) -> list[Path]:
    """Write ``<out_dir>/<id>_<frame>.png`` for each frame (default: first and middle scan)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from activelo_dist.data.kitti import KittiSequence
    from activelo_dist.data.synth.generate import label_path, read_synth_meta

    seq = KittiSequence(root, sequence_id, point_columns)
    if seq.n_scans == 0:
        raise DataError(f"{seq.velodyne_dir}: no scans to preview")
    available = [int(f) for f in seq.scan_frames]
    if not frames:
        frames = sorted({available[0], available[len(available) // 2]})
    missing = [f for f in frames if f not in set(available)]
    if missing:
        raise DataError(f"sequence {sequence_id}: no scan for frames {missing} (scans exist for frames "
                        f"{available[0]}..{available[-1]})")
    meta = read_synth_meta(root, sequence_id)
    if meta is not None:
        s = meta["spec"]["sensor"]
        fov, n_rows = (s["fov_down_deg"], s["fov_up_deg"]), int(s["n_beams"])
        n_cols = int(round(360.0 / s["azimuth_res_deg"]))
        w = meta["spec"]["weather"]
        title_extra = (f"{meta['spec']['scene']['scene_type']}, "
                       + (f"snow {w['snow_rate_mm_h']:.2f} mm/h" if w["kind"] == "snow" else "clear")
                       + f", {meta['spec']['traffic']['n_vehicles']} vehicles / {meta['spec']['traffic']['n_pedestrians']} pedestrians")
    else:
        fov, n_rows, n_cols, title_extra = (-24.8, 2.0), 64, 1024, ""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for f in frames:
        pts = seq.load_scan(f)
        lp = label_path(root, sequence_id, f)
        labels = np.fromfile(lp, dtype=np.uint32) if lp.is_file() else None
        if labels is not None and len(labels) != len(pts):
            logger.warning("%s: %d labels for %d points; ignoring labels", lp, len(labels), len(pts))
            labels = None
        fig = plt.figure(figsize=(13, 8.5))
        ax = fig.add_axes((0.05, 0.36, 0.5, 0.58))
        near = np.all(np.abs(pts[:, :2]) < extent_m, axis=1)
        if labels is not None:
            col = np.array([_CLASS_COLOURS.get(int(c), ("other", (0.5, 0.5, 0.5)))[1] for c in labels])
            order = np.argsort(np.isin(labels, [110, 252, 254, 258]))  # snow and movers on top
            ax.scatter(pts[order, 0][near[order]], pts[order, 1][near[order]], c=col[order][near[order]], s=0.6, linewidths=0)
            present = sorted(set(int(c) for c in np.unique(labels)) & set(_CLASS_COLOURS))
            for c in present:
                ax.scatter([], [], c=[_CLASS_COLOURS[c][1]], s=12, label=f"{_CLASS_COLOURS[c][0]} ({int((labels == c).sum())})")
            ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, markerscale=1.5)
        else:
            sc = ax.scatter(pts[near, 0], pts[near, 1], c=pts[near, 2], s=0.6, cmap="viridis", vmin=-3, vmax=5, linewidths=0)
            fig.colorbar(sc, ax=ax, label="z (m)")
        ax.plot([0], [0], marker=">", color="k", markersize=8)
        ax.set_xlim(-extent_m, extent_m)
        ax.set_ylim(-extent_m, extent_m)
        ax.set_aspect("equal")
        ax.set_xlabel("x forward (m)")
        ax.set_ylabel("y left (m)")
        ax.set_title(f"{sequence_id} frame {f}: {len(pts)} points, top-down (|x|,|y| < {extent_m:.0f} m)")
        ax2 = fig.add_axes((0.05, 0.05, 0.9, 0.24))
        img = _spherical(pts, fov, n_rows, n_cols)
        im = ax2.imshow(img, aspect="auto", cmap="turbo", vmin=0, vmax=60, interpolation="nearest",
                        extent=(180, -180, fov[0], fov[1]))
        fig.colorbar(im, ax=ax2, label="range (m)", pad=0.01)
        ax2.set_xlabel("azimuth (deg; 0 = forward, + = left)")
        ax2.set_ylabel("elevation (deg)")
        ax2.set_title(f"range image {n_rows} x {n_cols}" + (f" -- {title_extra}" if title_extra else ""))
        path = out_dir / f"{sequence_id}_{f:06d}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        written.append(path)
    return written
