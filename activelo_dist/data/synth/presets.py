"""Synthetic pool presets: typed specs of one sequence, and the preset builders.

A *preset* turns ``(seed, kitti_poses)`` into a list of ``SequenceSpec`` (pure parameters, no
geometry). ``generate_sequence(spec, out_root)`` (generate.py) turns one spec into files. The
per-sequence seed is derived from ``(preset seed, sequence index)`` so a sequence does not change
when another one is added or removed, and so that every sequence can be built on its own (one
Ray task each).

Difficulty: every snowy sequence draws one latent ``difficulty`` d ~ Beta(0.55, 3.5) (heavy
tail: median ~0.1, ~5% above 0.5), and d drives snowfall rate, scene openness, traffic and
speed, so that most sequences are redundant (light snow, suburban, little traffic) and a few
are hard (heavy snow, open area, traffic, fast) -- the shape of the paper's CADC pool.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from activelo_dist.errors import ConfigError, DataError

GENERATOR_VERSION = "2"
# Version of each preset's composition (sequence counts, lengths, splits), written beside a
# generated pool (synth_preset.json) so a pool of an older composition is not taken for the
# current one (``synth_job.check_pool_current``; pools written before this record have none).
# benchmark 3: 18 test sequences of 300 scans (6 per group) and a ``val`` split (2 per group)
# drawn from other seeds; before it, 19 test sequences of 110 scans (2/9/8) and no val split.
PRESET_VERSIONS = {"tiny": "1", "quickstart": "1", "benchmark": "3"}

SceneType = Literal["urban", "suburban", "open"]


class _Spec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SensorSpec(_Spec):
    """A spinning LiDAR. Defaults: Velodyne HDL-64E at 10 Hz (as in KITTI)."""

    name: str = "hdl64"
    n_beams: int = Field(64, ge=1)
    fov_up_deg: float = 2.0
    fov_down_deg: float = -24.8
    # 10 Hz: ~2083 firings per laser per revolution -> 360 / 2083 = 0.1728 deg.
    azimuth_res_deg: float = Field(0.1728, gt=0)
    min_range_m: float = Field(0.9, ge=0)
    max_range_m: float = Field(120.0, gt=0)
    # 1-sigma range noise (HDL-64E spec: < 2 cm).
    range_noise_m: float = Field(0.02, ge=0)
    # Per-ray random dropout in clear air (lost returns that no model explains).
    dropout: float = Field(0.005, ge=0, lt=1)
    # Detection threshold: a target of reflectance ref_reflectance is detected out to ref_range_m
    # in clear air (HDL-64E spec: 120 m for cars/foliage ~0.8; 50 m for pavement ~0.10).
    ref_range_m: float = Field(120.0, gt=0)
    ref_reflectance: float = Field(0.8, gt=0)
    # Log-normal sigma of the per-ray detection threshold (softens the range limit).
    threshold_jitter: float = Field(0.25, ge=0)
    # Beam radius at the exit window and full-angle divergence (snowflake echoes, weather.py).
    beam_radius_m: float = Field(0.005, gt=0)
    beam_divergence_mrad: float = Field(2.0, ge=0)
    intensity_noise: float = Field(0.02, ge=0)
    rate_hz: float = Field(10.0, gt=0)
    mount_height_m: float = Field(1.73, gt=0)
    # Random azimuth phase per revolution (real spinning sensors are not frame-locked).
    azimuth_jitter: bool = True

    @property
    def n_azimuth(self) -> int:
        return int(round(360.0 / self.azimuth_res_deg))

    @property
    def n_rays(self) -> int:
        return self.n_beams * self.n_azimuth


HDL64 = SensorSpec()
# The benchmark sensor: a 32-beam VLP-32C-like unit, coarse azimuth so a scan stays <= ~25k points.
BENCH32 = SensorSpec(name="vlp32-like", n_beams=32, fov_up_deg=10.0, fov_down_deg=-25.0, azimuth_res_deg=0.45,
                     max_range_m=80.0, range_noise_m=0.02)
QUICK16 = SensorSpec(name="vlp16-like", n_beams=16, fov_up_deg=8.0, fov_down_deg=-22.0, azimuth_res_deg=0.5,
                     max_range_m=80.0)
TINY = SensorSpec(name="tiny", n_beams=16, fov_up_deg=8.0, fov_down_deg=-22.0, azimuth_res_deg=1.0,
                  max_range_m=60.0)
SENSORS = {"hdl64": HDL64, "bench32": BENCH32, "quick16": QUICK16, "tiny": TINY}


class WeatherSpec(_Spec):
    """Clear air, or snow of a continuous intensity (docs/synth.md derives every constant)."""

    kind: Literal["clear", "snow"] = "clear"
    # Snowfall rate, liquid-water equivalent (mm/h). 0 = clear.
    snow_rate_mm_h: float = Field(0.0, ge=0)
    # Extinction alpha = c * R^b (1/m), i.e. Koschmieder visibility V = 3.912 / alpha = 1.0 km * R^-0.7.
    extinction_c: float = Field(3.9e-3, ge=0)
    extinction_b: float = Field(0.7, gt=0)
    # Flake effective optical diameters ~ exponential with this mean (mm; fitted on WADS at 5 mm/h).
    flake_mean_diameter_mm: float = Field(0.8, gt=0)
    flake_reflectance: float = Field(0.9, gt=0, le=1)
    # Fraction of beam-crossing flakes that register as an echo (fitted on WADS, docs/synth.md).
    flake_detection_efficiency: float = Field(0.12, ge=0, le=1)
    # Beyond this range no flake is considered (their echo is far below threshold anyway).
    flake_max_range_m: float = Field(30.0, gt=0)
    # Receiver near-field overlap for weak flake echoes (weather.py): 0 up to start, smooth rise
    # to 1 at full. Calibrated on WADS: no flakes in the first ~2 m, most at 5-10 m.
    flake_overlap_start_m: float = Field(3.0, ge=0)
    flake_overlap_full_m: float = Field(8.0, ge=0)
    # Flake echoes report rho_f f T O rounded down to steps of this size: one count of a Velodyne-style
    # reflectivity scale (100 counts = white diffuse), so weak flake echoes read 0. 0 = no steps.
    flake_intensity_step: float = Field(0.01, ge=0, le=1)
    # Flake echoes of an apparent reflectance below this read 0 (intensity noise floor of weak echoes).
    flake_intensity_floor: float = Field(0.025, ge=0, le=1)
    # Extra per-ray dropout per mm/h (window contamination, multiple scattering), capped.
    dropout_per_mm_h: float = Field(0.01, ge=0)
    max_weather_dropout: float = Field(0.3, ge=0, lt=1)

    @property
    def rate(self) -> float:
        return self.snow_rate_mm_h if self.kind == "snow" else 0.0


class SceneSpec(_Spec):
    scene_type: SceneType = "suburban"
    # Multiplies the placement probabilities of structures (1 = the scene type's default).
    density: float = Field(1.0, gt=0)
    # Largest ground grade (rise over run) of the smooth terrain.
    max_grade: float = Field(0.04, ge=0, le=0.3)
    # Vertex noise of the ground mesh (m, 1 sigma); off-road ground is 3x rougher.
    roughness_m: float = Field(0.02, ge=0)
    ground_spacing_m: float = Field(2.0, gt=0)


class TrafficSpec(_Spec):
    n_vehicles: int = Field(0, ge=0)
    n_pedestrians: int = Field(0, ge=0)

    @property
    def n_dynamic(self) -> int:
        return self.n_vehicles + self.n_pedestrians


class TrajectorySpec(_Spec):
    source: Literal["kitti", "procedural"] = "procedural"
    # KITTI replay: which ground-truth sequence and the poses folder holding <seq>.txt.
    kitti_sequence: str = ""
    kitti_poses: str = ""
    # Scans generated (a KITTI replay writes every pose of the real trajectory, scans for a window).
    n_scans: int = Field(36, ge=2)
    # Procedural: driving style, cruise speed (m/s), stop probability per speed change.
    style: Literal["city", "suburban", "highway"] = "city"
    cruise_speed_mps: float = Field(10.0, gt=0)
    stop_prob: float = Field(0.1, ge=0, le=1)
    max_turn_deg: float = Field(100.0, ge=0, le=180)
    # Procedural only: regenerate (deterministically) until the path is at least this long.
    min_length_m: float = Field(0.0, ge=0)


class SequenceSpec(_Spec):
    sequence_id: str
    index: int = Field(ge=0)
    seed: int = Field(ge=0)
    split: Literal["pool", "test", "val"] = "pool"
    group: str = ""
    domain: str = "general"
    difficulty: float = 0.0
    preset: str = ""
    sensor: SensorSpec = HDL64
    weather: WeatherSpec = WeatherSpec()
    scene: SceneSpec = SceneSpec()
    traffic: TrafficSpec = TrafficSpec()
    trajectory: TrajectorySpec = TrajectorySpec()
    write_labels: bool = True
    generator_version: str = GENERATOR_VERSION

    def catalog_meta(self) -> dict:
        """The catalog columns this spec decides (the rest come from the files)."""
        return {
            "domain": self.domain,
            "weather": self.weather.kind,
            "snow_rate": float(self.weather.rate),
            "n_dynamic": int(self.traffic.n_dynamic),
            "split": self.split,
            "group": self.group,
            "scene": self.scene.scene_type,
            "difficulty": float(self.difficulty),
            "seed": int(self.seed),
            "preset": self.preset,
            "trajectory_source": self.trajectory.source,
            "kitti_sequence": self.trajectory.kitti_sequence,
            "sensor": self.sensor.name,
        }


# ---------------------------------------------------------------------------------------------
# seeds
# ---------------------------------------------------------------------------------------------
def sequence_seed(seed: int, index: int) -> int:
    """Seed of sequence ``index`` of a pool generated with ``seed`` (independent streams)."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1, dtype=np.uint32)[0])


def _preset_rng(seed: int, name: str) -> np.random.Generator:
    tag = int.from_bytes(name.encode()[:8].ljust(8, b"\0"), "little")
    return np.random.default_rng(np.random.SeedSequence([int(seed), 0x5EED, tag]))


# ---------------------------------------------------------------------------------------------
# KITTI poses
# ---------------------------------------------------------------------------------------------
KITTI_SEQUENCES = [f"{i:02d}" for i in range(11)]
# Scene types given to the replayed KITTI drives (residential/city/highway/country, by eye).
KITTI_SCENES: dict[str, SceneType] = {
    "00": "suburban", "01": "open", "02": "suburban", "03": "open", "04": "suburban", "05": "suburban",
    "06": "urban", "07": "urban", "08": "suburban", "09": "suburban", "10": "suburban",
}


def resolve_kitti_poses(kitti_poses: str | Path | None, sequences: list[str], preset: str) -> Path:
    """Absolute poses folder holding ``<seq>.txt`` for every needed sequence, or a DataError."""
    hint = ("point it at a KITTI odometry poses folder (00.txt ... 10.txt) with --kitti-poses DIR "
            "(activelo data synth) or data.kitti_poses (config)")
    if not kitti_poses:
        raise DataError(f"preset '{preset}' replays KITTI trajectories {sequences} but no KITTI poses folder is set; {hint}")
    path = Path(kitti_poses).expanduser().resolve()
    if not path.is_dir():
        raise DataError(f"preset '{preset}' replays KITTI trajectories {sequences}: poses folder {path} not found; {hint}")
    missing = [s for s in sequences if not (path / f"{s}.txt").is_file()]
    if missing:
        raise DataError(f"preset '{preset}': poses folder {path} lacks {[m + '.txt' for m in missing]}; {hint}")
    return path


# ---------------------------------------------------------------------------------------------
# building blocks of presets
# ---------------------------------------------------------------------------------------------
_SCENE_TERRAIN = {  # max grade, roughness (m)
    "urban": (0.03, 0.01),
    "suburban": (0.05, 0.02),
    "open": (0.06, 0.04),
}


def _scene(rng: np.random.Generator, scene_type: SceneType, density: float | None = None) -> SceneSpec:
    grade, rough = _SCENE_TERRAIN[scene_type]
    return SceneSpec(
        scene_type=scene_type,
        density=float(density if density is not None else rng.uniform(0.7, 1.3)),
        max_grade=float(grade * rng.uniform(0.3, 1.0)),
        roughness_m=float(rough * rng.uniform(0.5, 1.5)),
    )


def _kitti_spec(index: int, seq: str, seed: int, poses_dir: Path, sensor: SensorSpec, n_scans: int,
                rng: np.random.Generator, preset: str) -> SequenceSpec:
    scene_type = KITTI_SCENES[seq]
    n_veh = int(rng.integers(1, 6))
    n_ped = int(rng.integers(0, 5)) if scene_type != "open" else 0
    return SequenceSpec(
        sequence_id=f"kitti{seq}", index=index, seed=sequence_seed(seed, index), split="pool", group="",
        domain="general", difficulty=0.3 if scene_type == "open" else 0.05, preset=preset, sensor=sensor,
        weather=WeatherSpec(kind="clear"), scene=_scene(rng, scene_type), traffic=TrafficSpec(n_vehicles=n_veh, n_pedestrians=n_ped),
        trajectory=TrajectorySpec(source="kitti", kitti_sequence=seq, kitti_poses=str(poses_dir), n_scans=n_scans),
    )


def _snowy_spec(index: int, sid: str, seed: int, sensor: SensorSpec, n_scans: int, rng: np.random.Generator,
                preset: str, difficulty: float) -> SequenceSpec:
    """A snowy pool sequence whose parameters follow the latent difficulty d in [0, 1]."""
    d = float(difficulty)
    # Snowfall: light for most, heavy for the tail. R in [0.2, ~6.5] mm/h.
    rate = 0.2 + 6.0 * d * rng.uniform(0.8, 1.1) + rng.uniform(0.0, 0.3)
    # Openness rises with difficulty.
    u = rng.uniform()
    p_open = 0.05 + 0.8 * d
    scene_type: SceneType = "open" if u < p_open else ("urban" if u < p_open + (1 - p_open) * 0.4 else "suburban")
    n_veh = int(rng.poisson(1.0 + 10.0 * d))
    n_ped = int(rng.poisson(0.5 + 4.0 * d)) if scene_type != "open" else 0
    highway = scene_type == "open" and rng.uniform() < 0.3 + 0.5 * d
    style = "highway" if highway else ("city" if scene_type == "urban" else "suburban")
    cruise = rng.uniform(18.0, 28.0) if highway else rng.uniform(6.0, 11.0) + 8.0 * d * rng.uniform(0.5, 1.0)
    return SequenceSpec(
        sequence_id=sid, index=index, seed=sequence_seed(seed, index), split="pool", group="", domain="snowy",
        difficulty=d, preset=preset, sensor=sensor, weather=WeatherSpec(kind="snow", snow_rate_mm_h=float(round(rate, 3))),
        scene=_scene(rng, scene_type, density=float(rng.uniform(0.8, 1.3) * (1.0 - 0.5 * d))),
        traffic=TrafficSpec(n_vehicles=n_veh, n_pedestrians=n_ped),
        trajectory=TrajectorySpec(source="procedural", n_scans=n_scans, style=style, cruise_speed_mps=float(cruise),
                                  stop_prob=float(0.15 * (1 - d)), max_turn_deg=float(60 + 60 * d)),
    )


SNOWY_1_MAX_RATE = 2.5  # mm/h: snowy_1 is light snow (below), snowy_2 heavy (at or above)
_MAX_DRAWS = 10_000


def _test_spec(index: int, sid: str, group: str, seed: int, sensor: SensorSpec, n_scans: int,
               rng: np.random.Generator, preset: str, min_length_m: float) -> SequenceSpec:
    """A test sequence drawn from the pool's world, conditioned on its group.

    ``snowy_1`` / ``snowy_2``: the pool's snowy distribution (latent difficulty, then scene,
    weather, traffic and driving style exactly as ``_snowy_spec``), rejection-sampled until the
    snow rate falls below / at or above ``SNOWY_1_MAX_RATE``. ``dynamic``: clear weather, heavy
    traffic, scene type drawn like the pool's clear part (the KITTI replays' scene types).
    Every test drive has no stops and is long enough for 100 m KITTI segments: the cruise speed
    is floored so that ``n_scans`` frames cover ``min_length_m`` (procedural_track still retries
    a bounded number of times, each faster).
    """
    if group == "dynamic":
        scene_types = list(KITTI_SCENES.values())
        scene_type: SceneType = scene_types[int(rng.integers(0, len(scene_types)))]
        if scene_type == "open":
            traffic = TrafficSpec(n_vehicles=int(rng.integers(20, 32)), n_pedestrians=0)
        else:
            traffic = TrafficSpec(n_vehicles=int(rng.integers(18, 26)), n_pedestrians=int(rng.integers(8, 14)))
        highway = scene_type == "open" and rng.uniform() < 0.5
        style = "highway" if highway else ("city" if scene_type == "urban" else "suburban")
        cruise = rng.uniform(18.0, 28.0) if highway else rng.uniform(8.0, 12.0)
        base = SequenceSpec(
            sequence_id=sid, index=index, seed=0, domain="general", difficulty=0.5, preset=preset, sensor=sensor,
            weather=WeatherSpec(kind="clear"), scene=_scene(rng, scene_type), traffic=traffic,
            trajectory=TrajectorySpec(source="procedural", style=style, cruise_speed_mps=float(cruise),
                                      max_turn_deg=float(rng.uniform(45, 95))),
        )
    elif group in ("snowy_1", "snowy_2"):
        for _ in range(_MAX_DRAWS):
            d = float(_difficulties(rng, 1)[0])
            base = _snowy_spec(index, sid, seed, sensor, n_scans, rng, preset, d)
            if (base.weather.rate < SNOWY_1_MAX_RATE) == (group == "snowy_1"):
                break
        else:  # pragma: no cover - P(rate >= 2.5) under the pool's distribution is ~0.1
            raise ConfigError(f"test group {group}: no draw of the pool's snowy distribution fell in the group")
    else:  # pragma: no cover - programming error
        raise ConfigError(f"unknown test group {group!r}")
    # Mean speed of a stop-free drive is ~0.9 x cruise: floor the cruise so n_scans frames cover the length.
    floor = 1.2 * min_length_m * sensor.rate_hz / max(n_scans - 1, 1)
    trajectory = base.trajectory.model_copy(update={
        "n_scans": n_scans, "stop_prob": 0.0, "min_length_m": min_length_m,
        "cruise_speed_mps": float(max(base.trajectory.cruise_speed_mps, floor))})
    return base.model_copy(update={"sequence_id": sid, "index": index, "seed": sequence_seed(seed, index),
                                   "split": "test", "group": group, "trajectory": trajectory})


def _difficulties(rng: np.random.Generator, n: int) -> np.ndarray:
    """Heavy-tailed latent difficulty: Beta(0.55, 3.5), the largest forced near the top."""
    d = rng.beta(0.55, 3.5, size=n)
    return np.clip(d, 0.0, 1.0)


# ---------------------------------------------------------------------------------------------
# presets
# ---------------------------------------------------------------------------------------------
def _build_pool(name: str, seed: int, kitti_poses: str | Path | None, *, sensor: SensorSpec, kitti_seqs: list[str],
                n_snowy: int, n_pool_scans: int, tests: dict[str, int], n_test_scans: int,
                min_test_length_m: float, vals: dict[str, int] | None = None) -> list[SequenceSpec]:
    rng = _preset_rng(seed, name)
    specs: list[SequenceSpec] = []
    index = 0
    if kitti_seqs:
        poses_dir = resolve_kitti_poses(kitti_poses, kitti_seqs, name)
        for seq in kitti_seqs:
            specs.append(_kitti_spec(index, seq, seed, poses_dir, sensor, n_pool_scans, rng, name))
            index += 1
    for k, d in enumerate(_difficulties(rng, n_snowy)):
        specs.append(_snowy_spec(index, f"snow{k:03d}", seed, sensor, n_pool_scans, rng, name, float(d)))
        index += 1
    prefix = {"dynamic": "test_dyn", "snowy_1": "test_s1_", "snowy_2": "test_s2_"}
    for group, n in tests.items():
        for k in range(n):
            specs.append(_test_spec(index, f"{prefix[group]}{k}", group, seed, sensor, n_test_scans, rng, name,
                                    min_test_length_m))
            index += 1
    # Validation: the test generator with its own random stream and other sequence indices (so
    # other per-sequence seeds); it never shares a sequence with the test split, and adding or
    # removing validation sequences changes no test sequence.
    val_rng = _preset_rng(seed, name + "-val")
    val_prefix = {"dynamic": "val_dyn", "snowy_1": "val_s1_", "snowy_2": "val_s2_"}
    index = max(index, 1000)
    for group, n in (vals or {}).items():
        for k in range(n):
            spec = _test_spec(index, f"{val_prefix[group]}{k}", group, seed, sensor, n_test_scans, val_rng, name,
                              min_test_length_m)
            specs.append(spec.model_copy(update={"split": "val"}))
            index += 1
    return specs


def preset_quickstart(seed: int = 0, kitti_poses: str | Path | None = None) -> list[SequenceSpec]:
    """9 pool (3 clear KITTI replays + 6 snowy) and 3 test sequences; ~1 minute on 2 cores.

    The quickstart must run on any fresh machine: where no KITTI poses folder is set or found
    (``data.kitti_poses: auto`` looks in ``../shared/data/kitti/poses``), its three
    clear sequences are procedural drives (urban, suburban, open) instead of KITTI replays, with a
    warning. The ``benchmark`` preset has no such fallback (the paper's protocol needs KITTI).
    """
    kitti = ["00", "01", "07"]
    if not kitti_poses:  # none given and none found at the usual place (an explicit wrong path still fails)
        logging.getLogger(__name__).warning(
            "quickstart: no KITTI poses folder found (data.kitti_poses / --kitti-poses); "
            "its 3 clear sequences are procedural drives instead of KITTI replays")
        kitti = []
    specs = _build_pool("quickstart", seed, kitti_poses, sensor=QUICK16, kitti_seqs=kitti, n_snowy=6,
                        n_pool_scans=20, tests={"dynamic": 1, "snowy_1": 1, "snowy_2": 1}, n_test_scans=50,
                        min_test_length_m=40.0)
    if kitti:
        return specs
    rng = _preset_rng(seed, "quickstart-clear")
    clear = []
    clear_scenes: tuple[SceneType, ...] = ("urban", "suburban", "open")
    for k, scene_type in enumerate(clear_scenes):
        clear.append(SequenceSpec(
            sequence_id=f"clear{k:03d}", index=100 + k, seed=sequence_seed(seed, 100 + k), split="pool",
            domain="general", difficulty=0.3 if scene_type == "open" else 0.05, preset="quickstart",
            sensor=QUICK16, weather=WeatherSpec(kind="clear"), scene=_scene(rng, scene_type),
            traffic=TrafficSpec(n_vehicles=int(rng.integers(1, 5)), n_pedestrians=int(rng.integers(0, 3))),
            trajectory=TrajectorySpec(source="procedural", n_scans=20, style=("city", "city", "highway")[k],
                                      cruise_speed_mps=float((8.0, 10.0, 20.0)[k]), stop_prob=0.0),
        ))
    return clear + specs


def preset_benchmark(seed: int = 0, kitti_poses: str | Path | None = None) -> list[SequenceSpec]:
    """The paper's protocol: 69 pool (11 KITTI 00-10 clear + 58 snowy), 18 test (6 dynamic, 6 snowy_1,
    6 snowy_2) and 6 val (2 per group) sequences; every test and val drive 300 scans, >= 250 m.

    Test sequences are long enough for dozens of 100-200 m KITTI segments each, so a group's
    t_rel rests on many segments of several drives rather than on one. ``val`` is for every tuning
    decision (generator, net, schedule); ``test`` only for the reported numbers."""
    return _build_pool("benchmark", seed, kitti_poses, sensor=BENCH32, kitti_seqs=KITTI_SEQUENCES, n_snowy=58,
                       n_pool_scans=36, tests={"dynamic": 6, "snowy_1": 6, "snowy_2": 6}, n_test_scans=300,
                       min_test_length_m=250.0, vals={"dynamic": 2, "snowy_1": 2, "snowy_2": 2})


def preset_tiny(seed: int = 0, kitti_poses: str | Path | None = None) -> list[SequenceSpec]:
    """Smallest pool for tests of other stages: no KITTI needed (2 clear procedural + 3 snowy, 3 test)."""
    rng = _preset_rng(seed, "tiny")
    specs: list[SequenceSpec] = []
    for k in range(2):
        scene_type: SceneType = ("urban", "suburban")[k]
        specs.append(SequenceSpec(
            sequence_id=f"clear{k:03d}", index=k, seed=sequence_seed(seed, k), split="pool", domain="general",
            difficulty=0.05, preset="tiny", sensor=TINY, weather=WeatherSpec(kind="clear"), scene=_scene(rng, scene_type),
            traffic=TrafficSpec(n_vehicles=2, n_pedestrians=1),
            trajectory=TrajectorySpec(source="procedural", n_scans=10, style="city", cruise_speed_mps=8.0, stop_prob=0.0),
        ))
    for k, d in enumerate((0.05, 0.2, 0.8)):
        specs.append(_snowy_spec(2 + k, f"snow{k:03d}", seed, TINY, 10, rng, "tiny", d))
    for k, group in enumerate(("dynamic", "snowy_1", "snowy_2")):
        sid = {"dynamic": "test_dyn0", "snowy_1": "test_s1_0", "snowy_2": "test_s2_0"}[group]
        specs.append(_test_spec(5 + k, sid, group, seed, TINY, 12, rng, "tiny", 8.0))
    return specs


PRESETS = {
    "tiny": preset_tiny,
    "quickstart": preset_quickstart,
    "benchmark": preset_benchmark,
}


def default_kitti_poses() -> Path | None:
    """The usual place of a KITTI poses folder: ``../shared/data/kitti/poses`` from the working
    directory or from the repository checkout; None where neither exists."""
    for base in (Path.cwd(), Path(__file__).resolve().parents[3]):
        p = (base / ".." / "shared" / "data" / "kitti" / "poses").resolve()
        if p.is_dir():
            return p
    return None


def build_preset(name: str, seed: int = 0, kitti_poses: str | Path | None = None) -> list[SequenceSpec]:
    """The sequence specs of preset ``name``; raises ConfigError for an unknown name.

    ``kitti_poses`` "auto" (or "") means: the usual place if it exists (``default_kitti_poses``).
    """
    try:
        builder = PRESETS[name]
    except KeyError:
        raise ConfigError(f"unknown synthetic preset {name!r}; expected one of {sorted(PRESETS)}") from None
    if kitti_poses is None or str(kitti_poses) in ("", "auto"):
        kitti_poses = default_kitti_poses()
    return builder(seed=seed, kitti_poses=kitti_poses)
