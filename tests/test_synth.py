"""Synthetic pool generator: geometry agrees with the written poses, snow behaves, determinism."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from activelo_dist.core.se3 import relative_poses, rotation_angle, se3_inverse
from activelo_dist.data.kitti import KittiSequence
from activelo_dist.data.synth import (
    SceneSpec,
    SensorSpec,
    SequenceSpec,
    TrafficSpec,
    TrajectorySpec,
    WeatherSpec,
    build_preset,
    build_world,
    generate_sequence,
    is_sequence_complete,
    read_labels,
)
from activelo_dist.data.synth.scene import DYNAMIC_LABELS, LABELS
from activelo_dist.data.synth.trajectory import kitti_lidar_poses, planar_track, representative_window
from activelo_dist.data.synth.weather import SnowModel, extinction_coefficient, visibility_m
from activelo_dist.errors import ConfigError, DataError

# Small sensors keep every test fast.
SENSOR_32 = SensorSpec(name="t32", n_beams=32, fov_up_deg=10.0, fov_down_deg=-25.0, azimuth_res_deg=0.6, max_range_m=60.0)
SENSOR_16 = SensorSpec(name="t16", n_beams=16, fov_up_deg=8.0, fov_down_deg=-22.0, azimuth_res_deg=0.8, max_range_m=60.0)


def make_spec(rate=0.0, scene="urban", sensor=SENSOR_32, n_scans=5, vehicles=0, pedestrians=0, seed=11,
              sid="seq", cruise=8.0) -> SequenceSpec:
    return SequenceSpec(
        sequence_id=sid, index=0, seed=seed, sensor=sensor,
        weather=WeatherSpec(kind="snow" if rate > 0 else "clear", snow_rate_mm_h=rate),
        scene=SceneSpec(scene_type=scene), traffic=TrafficSpec(n_vehicles=vehicles, n_pedestrians=pedestrians),
        trajectory=TrajectorySpec(source="procedural", n_scans=n_scans, style="city", cruise_speed_mps=cruise, stop_prob=0.0),
    )


def icp_point_to_plane(src: np.ndarray, tgt: np.ndarray) -> np.ndarray:
    """Coarse-to-fine open3d point-to-plane ICP; ``-> T_tgt_src``."""
    import open3d as o3d

    def cloud(x):
        return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(x[:, :3].astype(np.float64))).voxel_down_sample(0.1)

    a, b = cloud(src), cloud(tgt)
    b.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.0, max_nn=50))
    T = np.eye(4)
    for max_dist in (1.0, 0.5, 0.2):
        T = o3d.pipelines.registration.registration_icp(
            a, b, max_dist, T, o3d.pipelines.registration.TransformationEstimationPointToPlane(),
            o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=60, relative_fitness=1e-10, relative_rmse=1e-10),
        ).transformation
    return T


def outlier_proportion(scans: list[np.ndarray], T_world_lidar: np.ndarray, eps: float = 0.3) -> float:
    """Paper Eq. 6-7: share of points of scan i farther than eps from scan i+1 moved into frame i."""
    T_rel = relative_poses(T_world_lidar)  # T_i_{i+1}
    n_out = n_all = 0
    for i in range(len(scans) - 1):
        nxt = scans[i + 1][:, :3] @ T_rel[i][:3, :3].T + T_rel[i][:3, 3]
        d, _ = cKDTree(nxt).query(scans[i][:, :3])
        n_out += int((d > eps).sum())
        n_all += len(d)
    return n_out / n_all


def tree_hash(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


# ---------------------------------------------------------------------------------------------
# geometry agrees with the poses
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("scene", ["urban", "suburban", "open"])
def test_icp_between_written_clear_scans_recovers_written_relative_poses(tmp_path, scene):
    spec = make_spec(scene=scene, n_scans=5)
    row = generate_sequence(spec, tmp_path, nthreads=1)
    seq = KittiSequence(tmp_path, spec.sequence_id)  # read back through the KITTI reader (Tr, pose files)
    assert row["n_scans"] == seq.n_scans == 5 and row["n_frames"] == seq.n_poses == 5
    T_rel = relative_poses(seq.poses)
    steps = np.linalg.norm(T_rel[:, :3, 3], axis=1)
    assert steps.min() > 0.3, "the ego vehicle should move between scans"
    for i in range(seq.n_scans - 1):
        T_est = icp_point_to_plane(seq.load_scan(i + 1), seq.load_scan(i))  # maps scan i+1 into frame i
        E = se3_inverse(T_rel[i]) @ T_est
        assert np.linalg.norm(E[:3, 3]) < 0.05, f"pair {i}: translation error {np.linalg.norm(E[:3, 3]):.3f} m"
        assert np.degrees(rotation_angle(E[:3, :3])) < 0.2


def test_icp_fails_against_a_wrong_pose(tmp_path):
    """The ICP check above can fail: a pose perturbed by 0.2 m is told apart."""
    spec = make_spec(n_scans=2)
    world = build_world(spec, nthreads=1)
    a, _ = world.scan(0)
    b, _ = world.scan(1)
    T_true = relative_poses(world.poses)[0]
    T_est = icp_point_to_plane(b, a)
    T_wrong = T_true.copy()
    T_wrong[0, 3] += 0.2
    assert np.linalg.norm((se3_inverse(T_true) @ T_est)[:3, 3]) < 0.05
    assert np.linalg.norm((se3_inverse(T_wrong) @ T_est)[:3, 3]) > 0.15


# ---------------------------------------------------------------------------------------------
# weather
# ---------------------------------------------------------------------------------------------
def test_outlier_proportion_and_snow_returns_rise_with_snow_intensity():
    rates = [0.0, 1.0, 3.0, 6.0]
    s_o, snow_share, n_points, near_snow = [], [], [], []
    for rate in rates:
        world = build_world(make_spec(rate=rate, scene="suburban", sensor=SENSOR_16, n_scans=4), nthreads=1)
        out = [world.scan(int(f)) for f in world.scan_frames]
        scans = [p for p, _ in out]
        s_o.append(outlier_proportion(scans, world.poses))
        labels = np.concatenate([lab for _, lab in out])
        snow = np.concatenate([p[lab == LABELS["snow"]] for p, lab in out])
        snow_share.append(float((labels == LABELS["snow"]).mean()))
        n_points.append(np.mean([len(p) for p in scans]))
        if len(snow):
            near_snow.append(float(np.median(np.linalg.norm(snow[:, :3], axis=1))))
    assert snow_share[0] == 0.0
    assert all(np.diff(s_o) > 0), f"s_o not rising with snow: {dict(zip(rates, s_o, strict=True))}"
    assert all(np.diff(snow_share) > 0), snow_share
    assert n_points[-1] < n_points[0], "attenuation and dropout must remove returns"
    assert max(near_snow) < 15.0, f"falling-snow returns should sit near the sensor (median range {near_snow})"


def test_snow_model_figures():
    # Visibility 1 km at 1 mm/h (moderate/light boundary), < 400 m for heavy snow (> 4 mm/h).
    assert visibility_m(extinction_coefficient(1.0)) == pytest.approx(1003.1, rel=1e-3)
    assert visibility_m(extinction_coefficient(4.5)) < 400.0
    assert extinction_coefficient(0.0) == 0.0
    sensor = SENSOR_32
    light, heavy = SnowModel(WeatherSpec(kind="snow", snow_rate_mm_h=0.5), sensor), SnowModel(
        WeatherSpec(kind="snow", snow_rate_mm_h=5.0), sensor)
    assert 0 < light.expected_flakes_per_ray < heavy.expected_flakes_per_ray
    # Beyond the receiver overlap's rise only larger flakes are detectable farther away; inside
    # its start no flake is (near-field blanking of weak echoes, calibrated on WADS).
    D = heavy.detectable_diameter(np.array([8.0, 10.0, 15.0, 20.0]))
    assert np.all(np.diff(D) > 0)
    assert np.all(np.isinf(heavy.detectable_diameter(np.array([1.0, 2.0, 2.9]))))
    assert heavy.overlap(2.0) == 0.0 and heavy.overlap(8.0) == 1.0
    assert heavy.transmittance(50.0) < light.transmittance(50.0) < 1.0
    clear = SnowModel(WeatherSpec(kind="clear", snow_rate_mm_h=3.0), sensor)  # kind wins over the rate
    assert clear.alpha == 0.0 and clear.expected_flakes_per_ray == 0.0
    r, _ = clear.sample_flakes(100, np.random.default_rng(0))
    assert np.all(np.isinf(r))


def test_clear_air_detection_range_follows_reflectance():
    """Lidar equation: dark road fades first; a reflectance-0.8 target is seen to ~r_ref."""
    world = build_world(make_spec(scene="suburban", sensor=SENSOR_32, n_scans=2), nthreads=1)
    pts, lab = world.scan(0)
    r = np.linalg.norm(pts[:, :3], axis=1)
    road = r[lab == LABELS["road"]]
    assert road.max() < 120.0 * np.sqrt(0.14 / 0.8) * 1.5  # pavement-like reflectance <= 0.14 -> ~50 m
    assert pts[:, 3].min() >= 0.0 and pts[:, 3].max() <= 1.0


# ---------------------------------------------------------------------------------------------
# dynamic objects
# ---------------------------------------------------------------------------------------------
def test_dynamic_objects_move_between_frames():
    spec = make_spec(scene="urban", n_scans=6, vehicles=8, pedestrians=4)
    world = build_world(spec, nthreads=1)
    p0, p5 = world.traffic.positions(0), world.traffic.positions(5)
    kinds = [a.kind for a in world.traffic.agents]
    moved = np.linalg.norm(p5 - p0, axis=1)
    is_ped = np.array([k == "pedestrian" for k in kinds])
    assert np.all(moved[is_ped] > 0.3) and np.all(moved[is_ped] < 1.0)  # 1.0-1.6 m/s over 0.5 s
    assert np.all(moved[~is_ped] > 0.5)
    # In the scans: moving-object points of frame 0 (world frame) mostly have no counterpart in
    # frame 5, static points mostly do.
    T = world.T_world_lidar

    def world_points(f):
        pts, lab = world.scan(f)
        return pts[:, :3] @ T[f, :3, :3].T + T[f, :3, 3], lab

    a, la = world_points(0)
    b, _ = world_points(5)
    d, _ = cKDTree(b).query(a)
    dyn = np.isin(la, DYNAMIC_LABELS)
    static = np.isin(la, [LABELS["building"], LABELS["pole"], LABELS["car"]])
    assert dyn.sum() > 50, "moving objects should be seen"
    assert (d[dyn] > 0.3).mean() > 0.5
    assert (d[static] > 0.3).mean() < 0.35


def test_dynamic_layer_sector_restriction_is_exact():
    """Casting only the azimuth sectors of the moving objects gives the same hits as all rays."""
    from activelo_dist.data.synth.sensor import MeshLayer

    world = build_world(make_spec(scene="urban", n_scans=12, vehicles=10, pedestrians=6, sensor=SENSOR_16), nthreads=1)
    fractions = []
    for f in range(0, 12, 2):
        T = world.T_world_lidar[f]
        V, F, L, A, starts = world.traffic.mesh(f, near_xy=T[:2, 3], radius=75.0)
        full = world.lidar.cast([world.static_layer, MeshLayer(V, F, L, A)], T, 0.1, 1)
        sector = world.lidar.cast([world.static_layer, MeshLayer(V, F, L, A, starts)], T, 0.1, 1)
        np.testing.assert_array_equal(full.t, sector.t)
        np.testing.assert_array_equal(full.label, sector.label)
        fractions.append(len(world.lidar._sector_rays((V, starts), T, 0.1)) / world.lidar.n_rays)
        assert np.isin(full.label, DYNAMIC_LABELS).any() or f > 0
    assert np.mean(fractions) < 0.8, "the restriction should skip most rays"


# ---------------------------------------------------------------------------------------------
# files, determinism, restarts
# ---------------------------------------------------------------------------------------------
def test_same_seed_same_files_other_seed_other_files(tmp_path):
    spec = make_spec(rate=2.0, n_scans=3, vehicles=3, pedestrians=2, sensor=SENSOR_16)
    generate_sequence(spec, tmp_path / "a", nthreads=1)
    generate_sequence(spec, tmp_path / "b", nthreads=2)  # thread count must not matter
    generate_sequence(spec.model_copy(update={"seed": 12}), tmp_path / "c", nthreads=1)
    ha, hb, hc = (tree_hash(tmp_path / x) for x in "abc")
    assert ha == hb
    assert ha != hc
    # Sensor noise and geometry are shared by sequences that differ only in weather.
    clear = build_world(make_spec(rate=0.0, n_scans=2), nthreads=1)
    snowy = build_world(make_spec(rate=2.0, n_scans=2), nthreads=1)
    np.testing.assert_array_equal(clear.T_world_lidar, snowy.T_world_lidar)
    np.testing.assert_array_equal(clear.static.vertices, snowy.static.vertices)


def test_written_layout_labels_and_completion(tmp_path):
    spec = make_spec(rate=1.5, n_scans=3, vehicles=2, sensor=SENSOR_16, sid="snowx")
    row = generate_sequence(spec, tmp_path, nthreads=1)
    assert row["weather"] == "snow" and row["snow_rate"] == 1.5 and row["n_dynamic"] == 2
    assert row["scene"] == "urban" and row["seed"] == 11 and row["domain"] == "general"
    seq = KittiSequence(tmp_path, "snowx")
    np.testing.assert_allclose(seq.poses[0], np.eye(4), atol=1e-9)  # KITTI convention
    np.testing.assert_allclose(np.diff(seq.times), 0.1, atol=1e-6)
    for f, pts in seq.iter_scans():
        labels = read_labels(tmp_path, "snowx", f)
        assert pts.shape[1] == 4 and len(labels) == len(pts)
        assert np.linalg.norm(pts[:, :3], axis=1).min() >= spec.sensor.min_range_m - 0.1
    assert is_sequence_complete(tmp_path, spec)
    assert not is_sequence_complete(tmp_path, spec.model_copy(update={"seed": 99}))
    # A scan lost (killed run, disk trouble) makes the sequence incomplete; regeneration repairs it.
    seq.scan_path(1).unlink()
    assert not is_sequence_complete(tmp_path, spec)
    generate_sequence(spec, tmp_path, nthreads=1)
    assert is_sequence_complete(tmp_path, spec)
    assert not (tmp_path / ".synth_tmp").exists() or not any((tmp_path / ".synth_tmp").iterdir())


# ---------------------------------------------------------------------------------------------
# KITTI replay and presets
# ---------------------------------------------------------------------------------------------
def test_preset_needing_kitti_poses_says_where_to_point_it(tmp_path):
    for name in ("quickstart", "benchmark"):
        with pytest.raises(DataError) as err:
            build_preset(name, seed=0, kitti_poses=tmp_path / "no_such_folder")
        msg = str(err.value)
        assert "--kitti-poses" in msg and "data.kitti_poses" in msg and "no_such_folder" in msg
    (tmp_path / "poses").mkdir()
    (tmp_path / "poses" / "00.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(DataError, match="lacks"):
        build_preset("quickstart", seed=0, kitti_poses=tmp_path / "poses")
    with pytest.raises(ConfigError, match="unknown synthetic preset"):
        build_preset("nope")
    from activelo_dist.pipeline.synth_job import generate_pool

    with pytest.raises(DataError, match="--kitti-poses"):
        generate_pool("quickstart", tmp_path / "pool", kitti_poses=tmp_path / "missing", in_process=True)
    assert not (tmp_path / "pool" / "catalog.parquet").exists()


def test_benchmark_preset_mirrors_the_paper_protocol(kitti_root):
    specs = build_preset("benchmark", seed=0, kitti_poses=kitti_root / "poses")
    pool = [s for s in specs if s.split == "pool"]
    test = [s for s in specs if s.split == "test"]
    val = [s for s in specs if s.split == "val"]
    assert len(pool) == 69 and len(test) == 18 and len(val) == 6
    general = [s for s in pool if s.domain == "general"]
    assert [s.sequence_id for s in general] == [f"kitti{i:02d}" for i in range(11)]
    assert all(s.weather.kind == "clear" and s.trajectory.source == "kitti" for s in general)
    snowy = [s for s in pool if s.domain == "snowy"]
    assert len(snowy) == 58 and all(s.weather.kind == "snow" for s in snowy)
    for split, n in ((test, 6), (val, 2)):
        groups = {g: [s for s in split if s.group == g] for g in ("dynamic", "snowy_1", "snowy_2")}
        assert [len(v) for v in groups.values()] == [n, n, n]
        assert all(s.weather.kind == "clear" and s.traffic.n_dynamic >= 18 for s in groups["dynamic"])
        assert max(s.weather.rate for s in groups["snowy_1"]) < 2.5 <= min(s.weather.rate for s in groups["snowy_2"])
    # Test and val drives: no stops, 300 scans, long enough for dozens of 100-200 m segments
    assert all(s.trajectory.stop_prob == 0 and s.trajectory.n_scans == 300 and s.trajectory.min_length_m == 250
               and s.trajectory.cruise_speed_mps >= 1.2 * 250 * 10 / 299 - 1e-9 for s in test + val)
    # val: the same generator with other seeds; no sequence (id or seed) shared with test
    assert not {s.seed for s in val} & {s.seed for s in test + pool}
    assert all(s.sequence_id.startswith("val_") for s in val)
    ids = [s.sequence_id for s in specs]
    assert len(set(ids)) == len(ids) and len({s.seed for s in specs}) == len(specs)
    # Heavy-tailed difficulty: most snowy sequences easy, a few hard; hard ones snow harder.
    d = np.array([s.difficulty for s in snowy])
    rate = np.array([s.weather.rate for s in snowy])
    assert np.median(d) < 0.2 and d.max() > 0.4 and (d > 0.4).mean() < 0.2
    assert np.corrcoef(d, rate)[0, 1] > 0.8
    assert len({s.scene.scene_type for s in snowy}) == 3
    # Same seed -> same specs; the preset seed changes them.
    assert build_preset("benchmark", seed=0, kitti_poses=kitti_root / "poses") == specs
    assert build_preset("benchmark", seed=1, kitti_poses=kitti_root / "poses") != specs


def test_val_split_leaves_the_test_split_alone_and_old_pools_are_refused(kitti_root, tmp_path):
    """Val sequences come from their own random stream: the pool and test specs are those the
    preset builds without them; a pool written by an older preset version is not taken for this one."""
    from activelo_dist.data.synth import presets
    from activelo_dist.pipeline.synth_job import check_pool_current

    with_val = build_preset("benchmark", seed=0, kitti_poses=kitti_root / "poses")
    kw = dict(sensor=presets.BENCH32, kitti_seqs=presets.KITTI_SEQUENCES, n_snowy=58, n_pool_scans=36,
              tests={"dynamic": 6, "snowy_1": 6, "snowy_2": 6}, n_test_scans=300, min_test_length_m=250.0)
    without = presets._build_pool("benchmark", 0, kitti_root / "poses", **kw)
    assert [s for s in with_val if s.split != "val"] == without
    catalog = tmp_path / "pool" / "catalog.parquet"
    catalog.parent.mkdir()
    check_pool_current(catalog, "benchmark")  # no synth_preset.json: not a generated pool, not checked
    meta = {"preset": "benchmark", "seed": 0, "generator_version": presets.GENERATOR_VERSION, "sequences": []}
    (catalog.parent / "synth_preset.json").write_text(json.dumps(meta))  # written before preset versions
    with pytest.raises(ConfigError, match="preset version unrecorded, the code builds .* preset version 3"):
        check_pool_current(catalog, "benchmark")
    meta["preset_version"] = presets.PRESET_VERSIONS["benchmark"]
    (catalog.parent / "synth_preset.json").write_text(json.dumps(meta))
    check_pool_current(catalog, "benchmark")


def test_kitti_replay_keeps_the_real_planar_trajectory(tmp_path, kitti_root):
    spec = SequenceSpec(
        sequence_id="kitti04", index=0, seed=5, sensor=SENSOR_16, scene=SceneSpec(scene_type="suburban"),
        trajectory=TrajectorySpec(source="kitti", kitti_sequence="04", kitti_poses=str(kitti_root / "poses"), n_scans=3),
    )
    row = generate_sequence(spec, tmp_path, nthreads=1)
    real = kitti_lidar_poses(kitti_root / "poses", "04")
    assert row["n_frames"] == len(real) == 271 and row["n_scans"] == 3
    seq = KittiSequence(tmp_path, "kitti04")
    xy_real, yaw_real = planar_track(real)
    start = representative_window(xy_real, yaw_real, 3)
    assert list(seq.scan_frames) == [start, start + 1, start + 2]
    # Every step keeps the real horizontal distance and heading change (z comes from our terrain).
    rel = relative_poses(seq.poses)
    step_real = np.linalg.norm(np.diff(xy_real, axis=0), axis=1)
    step_ours = np.linalg.norm(rel[:, :2, 3], axis=1)
    np.testing.assert_allclose(step_ours, step_real, atol=0.02)
    yaw_ours = np.array([np.arctan2(r[1, 0], r[0, 0]) for r in rel])
    np.testing.assert_allclose(yaw_ours, np.diff(yaw_real), atol=np.radians(0.3))
    assert row["length_m"] == pytest.approx(step_real.sum(), rel=0.01)


def test_representative_window_prefers_a_typical_stretch():
    # 100 frames: standing for 40, then driving 1 m/frame straight.
    xy = np.concatenate([np.zeros((40, 2)), np.stack([np.arange(1, 61), np.zeros(60)], 1)])
    start = representative_window(xy, np.zeros(100), 20)
    v = np.linalg.norm(np.diff(xy[start:start + 20], axis=0), axis=1)
    assert v.mean() > 0.3, "a standing window is not representative of a drive"


@pytest.mark.ray
def test_generate_pool_with_ray_skips_complete_sequences(tmp_path, ray_local):
    from activelo_dist.data.catalog import read_catalog
    from activelo_dist.pipeline.synth_job import generate_pool

    out = tmp_path / "pool"
    (out / ".synth_tmp" / "snow000-deadbeef" / "sequences").mkdir(parents=True)  # leftover of a killed run
    cat = generate_pool("tiny", out, seed=3, workers=2)
    table = read_catalog(cat).to_pydict()
    specs = build_preset("tiny", seed=3)
    assert table["sequence_id"] == [s.sequence_id for s in specs]
    assert set(table["split"]) == {"pool", "test"} and "difficulty" in table and "scene" in table
    assert not (out / ".synth_tmp").exists() or not any((out / ".synth_tmp").iterdir())
    mtimes = {p: p.stat().st_mtime_ns for p in out.rglob("*.bin")}
    generate_pool("tiny", out, seed=3, workers=2)
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.bin")} == mtimes


def test_cli_synth_and_preview(tmp_path):
    from typer.testing import CliRunner

    from activelo_dist.cli import app

    runner = CliRunner()
    res = runner.invoke(app, ["data", "synth", "--preset", "tiny", "--out", str(tmp_path / "p"), "--no-ray", "--seed", "1"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "p" / "catalog.parquet").is_file()
    res = runner.invoke(app, ["data", "preview", str(tmp_path / "p"), "--sequence", "snow002", "--frames", "0,5",
                              "--out", str(tmp_path / "png")])
    assert res.exit_code == 0, res.output
    pngs = sorted((tmp_path / "png").glob("*.png"))
    assert [p.name for p in pngs] == ["snow002_000000.png", "snow002_000005.png"]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000 for p in pngs)
    res = runner.invoke(app, ["data", "preview", str(tmp_path / "p"), "--sequence", "snow002", "--frames", "99",
                              "--out", str(tmp_path / "png")])
    assert res.exit_code != 0


def test_quickstart_runs_without_kitti_and_benchmark_does_not(monkeypatch):
    """A fresh machine has no KITTI: quickstart uses procedural clear drives, benchmark stops."""
    from activelo_dist.data.synth import presets

    monkeypatch.setattr(presets, "default_kitti_poses", lambda: None)
    specs = presets.build_preset("quickstart", seed=0, kitti_poses="auto")
    clear = [s for s in specs if s.domain == "general" and s.split == "pool"]
    assert [s.sequence_id for s in clear] == ["clear000", "clear001", "clear002"]
    assert all(s.trajectory.source == "procedural" for s in clear)
    assert len(specs) == 12
    with pytest.raises(DataError, match="no KITTI poses folder is set"):
        presets.build_preset("benchmark", seed=0, kitti_poses="auto")
