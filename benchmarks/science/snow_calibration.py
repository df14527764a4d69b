"""Synthetic heavy snow against real heavy snow (WADS): falling-snow share, range profile, intensity.

Generates a few heavy-snow scans (BENCH32 sensor; suburban, urban and open scenes; a few seeds;
in memory), reads the ten labelled WADS scans (``../shared/data/wads``, label 110 = falling
snow, duplicates kept as distributed) and prints a side-by-side table of the statistics of
``activelo_dist.data.synth.calibration.snow_statistics``, the same at light snow, and the
falling-snow share per scene type. Intensities are compared on the sensor's count scale
(generator reflectance x 100, WADS counts as stored; calibration.py).

    python benchmarks/science/snow_calibration.py [--rate 5.0] [--seeds 1 2] [--plot docs/synth/snow_range_wads_vs_synth.png]

Last line: one JSON object of the figures. Runs in ~30 s on two shared CPU cores.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from activelo_dist.data.synth.calibration import (
    CALIBRATION_SCENES,
    CALIBRATION_SEEDS,
    HEAVY_SNOW_MM_H,
    LIGHT_SNOW_MM_H,
    RANGE_BINS,
    WADS_COUNTS_PER_UNIT,
    bin_names,
    load_wads,
    snow_statistics,
    synthetic_snow_scans,
)

sys.path.append(str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness
import harness  # noqa: E402

DEFAULT_WADS = Path(__file__).resolve().parents[3] / "shared" / "data" / "wads"


def bin_label(name: str) -> str:
    _, lo, hi = name.split("_")
    return f"> {lo} m" if hi == "inf" else f"{lo}-{hi} m"


def plot(path: Path, wads: dict, synth: dict, rate: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = bin_names()
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=120)
    ax.bar(x - 0.2, [wads[f"{n}_pct"] for n in names], 0.4, label=f"WADS (real, {wads['n_scans']} scans)")
    ax.bar(x + 0.2, [synth[f"{n}_pct"] for n in names], 0.4, label=f"synthetic {rate:g} mm/h ({synth['n_scans']} scans)")
    ax.set_xticks(x, [bin_label(n) for n in names])
    ax.set_ylabel("falling-snow points (%)")
    ax.set_xlabel("range")
    ax.set_title(f"Falling snow by range: share {wads['snow_share_pct']:.1f} % real, {synth['snow_share_pct']:.1f} % synthetic")
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--wads", default=str(DEFAULT_WADS))
    ap.add_argument("--rate", type=float, default=HEAVY_SNOW_MM_H, help="heavy snowfall of the generator (mm/h)")
    ap.add_argument("--light-rate", type=float, default=LIGHT_SNOW_MM_H)
    ap.add_argument("--seeds", type=int, nargs="+", default=list(CALIBRATION_SEEDS))
    ap.add_argument("--scans", type=int, default=3, help="scans per (scene, seed)")
    ap.add_argument("--plot", default=None, help="write a PNG range histogram of falling-snow points here")
    args = ap.parse_args()
    wads_root = Path(args.wads)
    if not (wads_root / "sequences" / "36" / "velodyne").is_dir():
        sys.exit(f"{wads_root}: no WADS scans (expected sequences/36/velodyne and labels)")

    t0 = time.perf_counter()
    wads_scans = load_wads(wads_root)
    wads = snow_statistics(wads_scans, counts_per_unit=WADS_COUNTS_PER_UNIT)
    wads_dedup = snow_statistics(wads_scans, counts_per_unit=WADS_COUNTS_PER_UNIT, dedupe=True)
    heavy = synthetic_snow_scans(args.rate, seeds=args.seeds, n_scans=args.scans)
    light = synthetic_snow_scans(args.light_rate, seeds=args.seeds, n_scans=args.scans)
    synth = snow_statistics([(p, lab) for _, p, lab in heavy])
    synth_light = snow_statistics([(p, lab) for _, p, lab in light])
    per_scene = {s: snow_statistics([(p, lab) for sc, p, lab in heavy if sc == s])["snow_share_pct"]
                 for s in CALIBRATION_SCENES}
    per_scan = [snow_statistics([(p, lab)])["snow_share_pct"] for _, p, lab in heavy]
    elapsed = time.perf_counter() - t0

    rows = [("falling snow, % of points", "snow_share_pct")] + [
        (f"  snow at {bin_label(n)}, %", f"{n}_pct") for n in bin_names()] + [
        ("snow with intensity 0, %", "snow_intensity_zero_pct"), ("scans", "n_scans"), ("points", "n_points")]
    head = f"{'':30s} {'WADS':>9s} {'WADS dedup':>11s} {'synth ' + format(args.rate, 'g') + ' mm/h':>14s} " \
           f"{'synth ' + format(args.light_rate, 'g') + ' mm/h':>14s}"
    print(head)
    print("-" * len(head))
    for title, key in rows:
        fmt = (lambda v: f"{v:.0f}") if key.startswith("n_") else (lambda v: f"{v:.1f}")
        print(f"{title:30s} {fmt(wads[key]):>9s} {fmt(wads_dedup[key]):>11s} {fmt(synth[key]):>14s} {fmt(synth_light[key]):>14s}")
    print("synthetic heavy-snow share by scene: " + ", ".join(f"{s} {v:.1f} %" for s, v in per_scene.items())
          + f"; per scan {min(per_scan):.1f}-{max(per_scan):.1f} %")
    print(f"range bins (m): {list(RANGE_BINS)}; seeds {args.seeds}, {args.scans} scans each; {elapsed:.1f} s")

    if args.plot:
        plot(Path(args.plot), wads, synth, args.rate)
        print(f"wrote {args.plot}")

    res = {"rate_mm_h": args.rate, "light_rate_mm_h": args.light_rate, "seeds": args.seeds,
           "wads_scans": wads["n_scans"], "synth_scans": synth["n_scans"],
           "wads_snow_share_pct": round(wads["snow_share_pct"], 2),
           "wads_dedup_snow_share_pct": round(wads_dedup["snow_share_pct"], 2),
           "synth_snow_share_pct": round(synth["snow_share_pct"], 2),
           "synth_light_snow_share_pct": round(synth_light["snow_share_pct"], 2)}
    for n in bin_names():
        res[f"wads_{n}_pct"] = round(wads[f"{n}_pct"], 2)
        res[f"synth_{n}_pct"] = round(synth[f"{n}_pct"], 2)
    res["wads_intensity_zero_pct"] = round(wads["snow_intensity_zero_pct"], 2)
    res["synth_intensity_zero_pct"] = round(synth["snow_intensity_zero_pct"], 2)
    res.update({f"synth_share_{s}_pct": round(v, 2) for s, v in per_scene.items()})
    res["seconds"] = round(elapsed, 1)
    harness.report(res)


if __name__ == "__main__":
    main()
