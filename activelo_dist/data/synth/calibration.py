"""Falling-snow statistics of labelled scans, to compare the snow model with real snow (WADS).

``snow_statistics(scans)`` takes ``[(points [M, >=4], labels [M])]`` -- synthetic scans from
``SequenceWorld.scan`` or real ones from ``load_wads`` -- and returns

* ``snow_share_pct``: falling-snow points (label 110) as a percentage of all points;
* ``bin_<lo>_<hi>_pct``: the range histogram of the falling-snow points over ``RANGE_BINS``
  (0-2 / 2-5 / 5-10 / 10-20 / 20-40 / > 40 m), percentages summing to 100;
* ``snow_intensity_zero_pct``: the share of falling-snow points whose intensity reads 0 counts.

Intensity scales differ: the generator writes reflectance in [0, 1] (generate.py), WADS stores
the sensor's whole-number counts 0-255, a Velodyne-style calibrated reflectivity on which 100
counts is a white diffuse target (1 count = 1 % reflectance; 101-255 are retro-reflectors).
``counts_per_unit`` converts: 1 for WADS, ``SYNTH_COUNTS_PER_UNIT`` = 100 for the generator; a
point reads 0 when ``round(intensity * counts_per_unit) == 0``. The scales agree on the other
points too: median 9 counts in WADS, reflectance 0.087 in heavy-snow BENCH32 scans.

No ray, torch or open3d here: numpy only (docs/synth.md, "Snow calibration").
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

SNOW_LABEL = 110
SYNTH_COUNTS_PER_UNIT = 100.0  # generator reflectance [0, 1] -> sensor counts (100 = white diffuse)
WADS_COUNTS_PER_UNIT = 1.0  # WADS stores counts
RANGE_BINS = (0.0, 2.0, 5.0, 10.0, 20.0, 40.0, np.inf)


def bin_names() -> list[str]:
    """``['bin_0_2', 'bin_2_5', 'bin_5_10', 'bin_10_20', 'bin_20_40', 'bin_40_inf']``."""
    def f(x: float) -> str:
        return "inf" if np.isinf(x) else f"{x:g}"

    return [f"bin_{f(a)}_{f(b)}" for a, b in zip(RANGE_BINS[:-1], RANGE_BINS[1:], strict=True)]


def snow_statistics(scans: Iterable[tuple[np.ndarray, np.ndarray]], counts_per_unit: float = SYNTH_COUNTS_PER_UNIT,
                    dedupe: bool = False) -> dict[str, float]:
    """Pooled falling-snow statistics of ``scans`` (every point of every scan counts once).

    ``labels`` may carry an instance id in the high 16 bits (SemanticKITTI); only the low 16
    bits are read. ``dedupe`` drops exact duplicate rows of a scan first (WADS as distributed
    repeats ~40 % of its rows). Returns the figures of the module docstring plus ``n_scans``,
    ``n_points`` and ``n_snow``; with no snow point the histogram and intensity figures are nan.
    """
    n_scans = n_points = 0
    counts = np.zeros(len(RANGE_BINS) - 1, dtype=np.int64)
    n_zero = 0
    for pts, lab in scans:
        pts = np.asarray(pts)
        lab = np.asarray(lab).astype(np.uint32) & np.uint32(0xFFFF)
        if len(pts) != len(lab):
            raise ValueError(f"scan {n_scans}: {len(pts)} points but {len(lab)} labels")
        if dedupe and len(pts):
            _, keep = np.unique(pts[:, :4], axis=0, return_index=True)
            keep = np.sort(keep)
            pts, lab = pts[keep], lab[keep]
        n_scans += 1
        n_points += len(pts)
        snow = lab == SNOW_LABEL
        if not snow.any():
            continue
        s = pts[snow].astype(np.float64)
        counts += np.histogram(np.linalg.norm(s[:, :3], axis=1), bins=np.asarray(RANGE_BINS))[0]
        n_zero += int(np.count_nonzero(np.rint(s[:, 3] * counts_per_unit) == 0))
    n_snow = int(counts.sum())
    out: dict[str, float] = {"n_scans": n_scans, "n_points": n_points, "n_snow": n_snow,
                             "snow_share_pct": 100.0 * n_snow / n_points if n_points else float("nan")}
    for name, c in zip(bin_names(), counts, strict=True):
        out[f"{name}_pct"] = 100.0 * float(c) / n_snow if n_snow else float("nan")
    out["snow_intensity_zero_pct"] = 100.0 * n_zero / n_snow if n_snow else float("nan")
    return out


def load_wads(root: str | Path, sequence: str = "36") -> list[tuple[np.ndarray, np.ndarray]]:
    """WADS scans as stored (duplicates kept): ``[(points [M, 4] float32 x y z intensity 0-255, labels [M] uint32)]``.

    ``root`` holds ``sequences/<sequence>/velodyne/*.bin`` and ``labels/*.label`` (frame order).
    """
    seq = Path(root) / "sequences" / sequence
    out = []
    for f in sorted((seq / "velodyne").glob("*.bin")):
        pts = np.fromfile(f, dtype=np.float32).reshape(-1, 4)
        lab = np.fromfile(seq / "labels" / (f.stem + ".label"), dtype=np.uint32)
        out.append((pts, lab))
    return out


# Scenes and seeds of the calibration (benchmarks/science/snow_calibration.py, tests/test_snow_calibration.py).
CALIBRATION_SCENES = ("suburban", "urban", "open")
CALIBRATION_SEEDS = (1, 2)
HEAVY_SNOW_MM_H = 5.0  # the generator's heavy snow, calibrated on WADS
LIGHT_SNOW_MM_H = 1.0


def synthetic_snow_scans(rate_mm_h: float, scenes=CALIBRATION_SCENES, seeds=CALIBRATION_SEEDS, n_scans: int = 3,
                         sensor=None, nthreads: int = 0, weather_overrides: dict | None = None,
                         ) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Generated snowy scans in memory: ``[(scene, points [M, 4], labels [M])]``, every frame of every world.

    One procedural world per (scene, seed) with the default snow model at ``rate_mm_h`` (plus
    ``weather_overrides``), BENCH32 sensor unless ``sensor``, two vehicles, ``n_scans`` frames.
    """
    from activelo_dist.data.synth.generate import build_world
    from activelo_dist.data.synth.presets import (
        BENCH32,
        SceneSpec,
        SequenceSpec,
        TrafficSpec,
        TrajectorySpec,
        WeatherSpec,
    )

    sensor = BENCH32 if sensor is None else sensor
    weather = WeatherSpec(kind="snow", snow_rate_mm_h=float(rate_mm_h), **(weather_overrides or {}))
    out = []
    for scene in scenes:
        for seed in seeds:
            spec = SequenceSpec(sequence_id=f"cal-{scene}-{seed}", index=0, seed=int(seed), sensor=sensor, weather=weather,
                                scene=SceneSpec(scene_type=scene), traffic=TrafficSpec(n_vehicles=2),
                                trajectory=TrajectorySpec(n_scans=n_scans, style="suburban"))
            world = build_world(spec, nthreads=nthreads)
            for f in world.scan_frames:
                pts, lab = world.scan(int(f))
                out.append((scene, pts, lab))
    return out
