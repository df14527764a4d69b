"""Synthetic LiDAR speed: scans and rays per second per core (open3d raycasting on 1 thread).

    python benchmarks/perf/synth_speed.py [--frames 40] [--threads 1]

Measures, for the default HDL-64E-like sensor and the benchmark preset's 32-beam sensor:
* raw open3d ``cast_rays`` throughput on the static scene (the limit to approach),
* full scan simulation (static + per-frame dynamic scene, snow model, noise): scans/s, rays/s,
* for the benchmark sensor, ``generate_sequence`` end to end (scans written to disk),
* the per-frame cost of the two ways of moving dynamic objects: a small dynamic scene built
  each frame (what the generator does) against rebuilding the whole scene each frame.
Per-core figures are process CPU time (the machine may be shared; wall-clock rates are printed
beside them), with open3d on ``--threads`` threads and BLAS pinned to one thread.
The last line of stdout is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from activelo_dist.data.synth import (  # noqa: E402
    SceneSpec,
    SequenceSpec,
    TrafficSpec,
    TrajectorySpec,
    WeatherSpec,
    build_world,
    generate_sequence,
)
from activelo_dist.data.synth.presets import BENCH32, HDL64  # noqa: E402

sys.path.append(str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness
import harness  # noqa: E402


def spec_for(sensor, n_frames: int, rate: float) -> SequenceSpec:
    return SequenceSpec(
        sequence_id="bench", index=0, seed=123, sensor=sensor,
        weather=WeatherSpec(kind="snow" if rate > 0 else "clear", snow_rate_mm_h=rate),
        scene=SceneSpec(scene_type="urban"), traffic=TrafficSpec(n_vehicles=8, n_pedestrians=4),
        trajectory=TrajectorySpec(n_scans=n_frames, style="city", cruise_speed_mps=10.0, stop_prob=0.0),
    )


def time_scans(sensor, n_frames: int, rate: float, threads: int) -> dict:
    import open3d as o3d

    world = build_world(spec_for(sensor, n_frames, rate), nthreads=threads)
    world.scan(0)  # warm-up
    # Raw raycasting on the static scene alone.
    dirs = world.lidar.local_directions(0.0)
    T = world.T_world_lidar[0]
    rays = np.empty((len(dirs), 6), dtype=np.float32)
    rays[:, :3], rays[:, 3:] = T[:3, 3], dirs @ T[:3, :3].T
    rays_t = o3d.core.Tensor(rays)
    t0 = time.process_time()
    for _ in range(n_frames):
        world.static_layer.scene.cast_rays(rays_t, nthreads=threads)
    raw = (time.process_time() - t0) / n_frames
    t0, w0 = time.process_time(), time.perf_counter()
    n_pts = 0
    for f in world.scan_frames:
        n_pts += len(world.scan(int(f))[0])
    full = (time.process_time() - t0) / n_frames
    wall = (time.perf_counter() - w0) / n_frames
    return {"rays": world.lidar.n_rays, "raw_cast_s": raw, "scan_s": full, "wall_s": wall, "points": n_pts / n_frames,
            "static_triangles": int(len(world.static.triangles))}


def time_dynamic_strategies(n_frames: int, threads: int) -> dict:
    """CPU per frame of the ray casting with moving objects: a small dynamic scene built each
    frame next to the static one (sector-restricted rays) vs rebuilding static + dynamic."""
    from activelo_dist.data.synth.sensor import MeshLayer

    world = build_world(spec_for(BENCH32, n_frames, 0.0), nthreads=threads)
    st, lidar = world.static, world.lidar
    t_dyn = t_full = 0.0
    for f in range(n_frames):
        T = world.T_world_lidar[f]
        V, F, L, A, starts = world.traffic.mesh(f)
        t0 = time.process_time()
        lidar.cast([world.static_layer, MeshLayer(V, F, L, A, starts)], T, 0.0, threads)
        t_dyn += time.process_time() - t0
        t0 = time.process_time()
        full = MeshLayer(np.concatenate([st.vertices, V]), np.concatenate([st.triangles, F + len(st.vertices)]),
                         np.concatenate([st.labels, L]), np.concatenate([st.albedo, A]))
        lidar.cast([full], T, 0.0, threads)
        t_full += time.process_time() - t0
    return {"dynamic_layer_ms": 1e3 * t_dyn / n_frames, "rebuild_full_scene_ms": 1e3 * t_full / n_frames}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--threads", type=int, default=1, help="open3d raycasting threads (1 = per-core figures)")
    args = ap.parse_args()
    n, th = args.frames, args.threads
    hdl = time_scans(HDL64, n, 0.0, th)
    hdl_snow = time_scans(HDL64, n, 3.0, th)
    b32 = time_scans(BENCH32, n, 0.0, th)
    b32_snow = time_scans(BENCH32, n, 3.0, th)
    with tempfile.TemporaryDirectory() as tmp:
        spec = spec_for(BENCH32, n, 3.0)
        t0, w0 = time.process_time(), time.perf_counter()
        generate_sequence(spec, tmp, nthreads=th)
        gen, gen_wall = time.process_time() - t0, time.perf_counter() - w0
        disk = sum(p.stat().st_size for p in Path(tmp).rglob("*") if p.is_file())
    dyn = time_dynamic_strategies(min(n, 20), th)
    for name, r in (("hdl64 clear", hdl), ("hdl64 snow 3 mm/h", hdl_snow), ("bench32 clear", b32),
                    ("bench32 snow 3 mm/h", b32_snow)):
        print(f"{name:<22} {r['rays']:>7} rays  {r['points']:>8.0f} pts/scan  raw cast {r['rays'] / r['raw_cast_s'] / 1e6:5.2f} Mrays/s  "
              f"full scan {1 / r['scan_s']:6.1f} scans/s ({r['rays'] / r['scan_s'] / 1e6:5.2f} Mrays/s; wall {1 / r['wall_s']:6.1f}/s)  "
              f"[{r['static_triangles']} static triangles]")
    print(f"generate_sequence bench32 snow: {n} scans in {gen:.2f} s CPU ({gen_wall:.2f} s wall) incl. build + disk ({n / gen:.1f} scans/s, "
          f"{disk / n / 1024:.0f} KiB/scan)")
    print(f"dynamic objects: per-frame dynamic scene {dyn['dynamic_layer_ms']:.1f} ms vs full rebuild "
          f"{dyn['rebuild_full_scene_ms']:.1f} ms (incl. casting)")
    figures = {
        "threads": th,
        "hdl64_scans_per_s_per_core": round(1 / hdl["scan_s"], 2),
        "rays_per_s_per_core": round(hdl["rays"] / hdl["scan_s"], 0),
        "hdl64_raw_cast_rays_per_s_per_core": round(hdl["rays"] / hdl["raw_cast_s"], 0),
        "hdl64_snow_scans_per_s_per_core": round(1 / hdl_snow["scan_s"], 2),
        "hdl64_points_per_scan": round(hdl["points"], 0),
        "bench32_scans_per_s_per_core": round(1 / b32["scan_s"], 2),
        "bench32_snow_scans_per_s_per_core": round(1 / b32_snow["scan_s"], 2),
        "bench32_rays_per_s_per_core": round(b32["rays"] / b32["scan_s"], 0),
        "bench32_points_per_scan": round(b32["points"], 0),
        "bench32_generate_scans_per_s_incl_disk": round(n / gen, 2),
        "bench32_disk_kib_per_scan": round(disk / n / 1024, 1),
        "dynamic_layer_ms": round(dyn["dynamic_layer_ms"], 2),
        "rebuild_full_scene_ms": round(dyn["rebuild_full_scene_ms"], 2),
    }
    harness.report(figures)


if __name__ == "__main__":
    main()
