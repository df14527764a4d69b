"""A spinning LiDAR on open3d's RaycastingScene: rays, hits, detection, noise, reflectance.

One scan is instantaneous (no motion distortion): every ray leaves the sensor origin of the
frame's pose. Per ray, in this order (docs/synth.md):

1. Geometry: the nearest hit over the static scene and this frame's dynamic scene
   (range r_s, surface reflectance rho at 905 nm, incidence cosine, label).
2. Detection (lidar equation for an extended target, in threshold units):
   ``S_s = rho * (1 - f_flake) * T(r_s) * C / r_s^2`` with ``C = r_ref^2 / rho_ref``, so a target of
   reflectance rho_ref is detected out to r_ref in clear air (HDL-64E: 0.8 at 120 m; pavement 0.10
   then reaches 42 m, the spec's "50 m for pavement"). Detected when ``S >= J``, J a per-ray
   log-normal threshold jitter (soft range limit).
3. Falling snow (weather.py): the first detectable flake on the ray, if nearer than the surface,
   returns an echo ``S_f`` (receiver overlap included: no flake echoes in the first ~3 m); the
   sensor reports the strongest return (HDL-64E in KITTI), so the flake wins when ``S_f > S_s``;
   it also shadows a fraction f_flake of the beam from the surface.
4. Dropout: sensor dropout plus the weather's; range noise N(0, sigma_r); min/max range cut.
5. Reported reflectance: ``rho * (0.4 + 0.6 cos(incidence)) * T(r) * (1 - f_flake) + noise`` in [0, 1];
   a flake reports ``rho_f * f * T(r_f) * O(r_f)``, 0 below a floor, in 0.01 steps, no noise
   (``SnowModel.flake_intensity``: weak flake echoes read 0).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from activelo_dist.data.synth.presets import SensorSpec
from activelo_dist.data.synth.scene import LABELS
from activelo_dist.data.synth.weather import SnowModel


@dataclass
class RayHits:
    t: np.ndarray  # [N] range to the nearest surface (inf: none)
    albedo: np.ndarray  # [N] reflectance of the hit surface
    cos_inc: np.ndarray  # [N] |cos| of the incidence angle
    label: np.ndarray  # [N] uint32 label of the hit surface


class MeshLayer:
    """One RaycastingScene plus per-triangle labels and reflectances (plus a trailing 'miss' entry)."""

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray, labels: np.ndarray, albedo: np.ndarray,
                 object_starts: np.ndarray | None = None):
        import open3d as o3d

        # Optional first-vertex index of each object: rays are then cast into this layer only in
        # the azimuth sectors the objects occupy (Lidar._sector_rays).
        self.objects = None if object_starts is None else (np.asarray(vertices, dtype=np.float64),
                                                            np.asarray(object_starts, dtype=np.int64))

        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(
            o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32)),  # type: ignore[call-overload]
            o3d.core.Tensor(np.ascontiguousarray(triangles, dtype=np.uint32)),  # type: ignore[call-overload]
        )
        self.n_triangles = len(triangles)
        # Index n_triangles is what a miss (open3d's INVALID_ID, clipped) looks up.
        self.labels = np.append(np.asarray(labels, dtype=np.uint32), np.uint32(0))
        self.albedo = np.append(np.asarray(albedo, dtype=np.float32), np.float32(0.0))


class Lidar:
    """Ray pattern and measurement model of one ``SensorSpec``."""

    def __init__(self, spec: SensorSpec):
        self.spec = spec
        elev = np.deg2rad(np.linspace(spec.fov_down_deg, spec.fov_up_deg, spec.n_beams))  # [B]
        az = np.arange(spec.n_azimuth) * np.deg2rad(spec.azimuth_res_deg)  # [A]
        E, A = np.meshgrid(elev, az, indexing="ij")  # beam-major order (ring by ring)
        self.dirs = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], axis=-1).reshape(-1, 3)  # [N, 3]
        self.dirs32 = self.dirs.astype(np.float32)
        self.beam = np.repeat(np.arange(spec.n_beams), spec.n_azimuth)
        self.C = spec.ref_range_m**2 / spec.ref_reflectance
        self._rays = np.empty((len(self.dirs), 6), dtype=np.float32)

    @property
    def n_rays(self) -> int:
        return len(self.dirs)

    @staticmethod
    def phase_rotation(phase: float) -> np.ndarray:
        """Rotation of the ray pattern by ``phase`` rad about the sensor z axis. ``[3, 3]``."""
        c, s = np.cos(phase), np.sin(phase)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def local_directions(self, phase: float) -> np.ndarray:
        """Ray directions in the sensor frame after rotating the pattern by ``phase``. ``[N, 3]``."""
        return self.dirs @ self.phase_rotation(phase).T

    def cast(self, layers: Sequence[MeshLayer | None], T_world_lidar: np.ndarray, phase: float = 0.0,
             nthreads: int = 0) -> RayHits:
        """Nearest hit of every ray (pattern rotated by ``phase``) over all layers."""
        import open3d as o3d

        R = T_world_lidar[:3, :3] @ self.phase_rotation(phase)
        rays = self._rays
        rays[:, :3] = T_world_lidar[:3, 3]
        np.matmul(self.dirs32, R.T.astype(np.float32), out=rays[:, 3:])
        rays_t = o3d.core.Tensor.from_numpy(rays)
        # best (t_hit) is set with albedo, cos_inc and label by the first non-empty layer
        best: np.ndarray | None = None
        albedo: np.ndarray = np.empty(0)
        cos_inc: np.ndarray = np.empty(0)
        label: np.ndarray = np.empty(0)
        for layer in layers:
            if layer is None or layer.n_triangles == 0:
                continue
            if best is None:  # first layer: every ray, take everything
                ans = layer.scene.cast_rays(rays_t, nthreads=nthreads)
                th = ans["t_hit"].numpy()
                pid = np.minimum(ans["primitive_ids"].numpy(), layer.n_triangles)
                best = th.copy()
                albedo = layer.albedo[pid]
                label = layer.labels[pid]
                cos_inc = np.abs(np.einsum("ij,ij->i", ans["primitive_normals"].numpy(), rays[:, 3:]))
                continue
            sub = None if layer.objects is None else self._sector_rays(layer.objects, T_world_lidar, phase)
            if sub is None:
                ans = layer.scene.cast_rays(rays_t, nthreads=nthreads)
                th = ans["t_hit"].numpy()
                closer = np.flatnonzero(th < best)  # inf never wins
                idx = closer
            else:
                if len(sub) == 0:
                    continue
                ans = layer.scene.cast_rays(o3d.core.Tensor.from_numpy(rays[sub]), nthreads=nthreads)
                th = ans["t_hit"].numpy()
                closer = np.flatnonzero(th < best[sub])
                idx = sub[closer]
            if len(idx) == 0:
                continue
            pid = ans["primitive_ids"].numpy()[closer]
            best[idx] = th[closer]
            albedo[idx] = layer.albedo[pid]
            label[idx] = layer.labels[pid]
            cos_inc[idx] = np.abs(np.einsum("ij,ij->i", ans["primitive_normals"].numpy()[closer], rays[idx, 3:]))
        if best is None:
            n = len(rays)
            return RayHits(np.full(n, np.inf, np.float32), np.zeros(n, np.float32), np.zeros(n, np.float32),
                           np.zeros(n, np.uint32))
        return RayHits(best, albedo, cos_inc, label)

    def _sector_rays(self, objects: tuple[np.ndarray, np.ndarray], T_world_lidar: np.ndarray, phase: float) -> np.ndarray:
        """Indices of the rays whose azimuth lies within the azimuth span of some object.

        ``objects = (vertices [n, 3] world, start index of each object's vertices [k])``. A ray can
        meet an object only if its horizontal projection crosses the object's horizontal
        footprint, whose azimuth span is that of its vertices (convex hull); an object whose
        span reaches pi (around the sensor) takes every ray.
        """
        V, starts = objects
        v = (V - T_world_lidar[:3, 3]) @ T_world_lidar[:3, :3]  # sensor frame [n, 3]
        az_v = np.arctan2(v[:, 1], v[:, 0])
        centre = np.add.reduceat(v[:, :2], starts, axis=0)  # direction of each object's mean vertex
        theta = np.arctan2(centre[:, 1], centre[:, 0])  # [k]
        counts = np.diff(np.append(starts, len(V)))
        rel = np.angle(np.exp(1j * (az_v - np.repeat(theta, counts))))  # (-pi, pi]
        lo, hi = np.minimum.reduceat(rel, starts), np.maximum.reduceat(rel, starts)
        if np.any(hi - lo > np.pi - 1e-3):
            return np.arange(len(self.dirs))
        res = np.deg2rad(self.spec.azimuth_res_deg)
        az = np.arange(self.spec.n_azimuth) * res + phase  # [A] sensor azimuth of each column
        diff = np.angle(np.exp(1j * (az[None, :] - theta[:, None])))  # [k, A]
        cols = np.any((diff >= (lo - res)[:, None]) & (diff <= (hi + res)[:, None]), axis=0)
        return np.flatnonzero(np.tile(cols, self.spec.n_beams))

    def measure(self, hits: RayHits, phase: float, snow: SnowModel, rng_sensor: np.random.Generator,
                rng_weather: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Detected returns of one scan. ``-> points [M, 4] float32 (x y z reflectance), labels [M] uint32``.

        ``rng_sensor`` draws a fixed number of values per ray whatever the weather, so two
        sequences that differ only in snow see the same sensor noise.
        """
        sp = self.spec
        n = len(hits.t)
        f32 = np.float32
        # Sensor randomness (fixed shapes).
        noise = rng_sensor.standard_normal(n, dtype=f32) * f32(sp.range_noise_m)
        jitter = np.exp(rng_sensor.standard_normal(n, dtype=f32) * f32(sp.threshold_jitter))
        drop = rng_sensor.random(n, dtype=f32) < sp.dropout
        inten_noise = rng_sensor.standard_normal(n, dtype=f32) * f32(sp.intensity_noise)

        r_s = np.minimum(hits.t, f32(1e6))  # inf (no hit) -> far, fails the range test below
        has_surface = r_s <= sp.max_range_m
        snowing = snow.alpha > 0
        T_s = snow.transmittance(r_s).astype(f32) if snowing else None
        # Surface echo (lidar equation, Lambertian extended target) in threshold units.
        S_s = hits.albedo * f32(self.C) / (r_s * r_s)
        if snowing:
            S_s *= T_s
        use_f = None
        if snow.expected_flakes_per_ray > 0:
            # Falling snow: first detectable flake per ray (weather randomness).
            r_f, D_f = snow.sample_flakes(n, rng_weather)
            first = np.flatnonzero(r_f < r_s)
            rf = r_f[first]
            fill = snow.fill_fraction(D_f[first], rf)
            S_f = snow.flake_signal(D_f[first], rf)  # weak echo: receiver overlap included
            S_s[first] *= (1.0 - fill).astype(f32)  # the flake shadows part of the beam
            win = (S_f >= jitter[first]) & (S_f > S_s[first])  # strongest return
            use_f = np.zeros(n, dtype=bool)
            use_f[first[win]] = True
            r = r_s.copy()
            r[first[win]] = rf[win]
            flake_inten = np.zeros(n, dtype=f32)
            flake_inten[first[win]] = snow.flake_intensity(D_f[first[win]], rf[win])
            shadow = np.ones(n, dtype=f32)
            shadow[first] = 1.0 - fill
        else:
            r = r_s
        if snow.dropout > 0:
            drop |= rng_weather.random(n, dtype=f32) < snow.dropout
        use_s = has_surface & (S_s >= jitter)
        if use_f is not None:
            use_s &= ~use_f
            keep = use_s | use_f
        else:
            keep = use_s
        r = r + noise
        keep &= ~drop & (r >= sp.min_range_m) & (r <= sp.max_range_m)

        idx = np.flatnonzero(keep)
        inten = hits.albedo[idx] * (f32(0.4) + f32(0.6) * hits.cos_inc[idx])
        if T_s is not None:  # snowing
            inten *= T_s[idx]
        if use_f is not None:
            inten *= shadow[idx]
            fi = use_f[idx]
            inten[fi] = flake_inten[idx][fi]
        label = hits.label[idx]
        if use_f is not None:
            label = np.where(use_f[idx], np.uint32(LABELS["snow"]), label).astype(np.uint32)
        pts = np.empty((len(idx), 4), dtype=f32)
        dirs_local = self.dirs32[idx] @ self.phase_rotation(phase).T.astype(f32)
        pts[:, :3] = dirs_local * r[idx, None]
        if use_f is not None:
            inten_noise[idx[fi]] = 0.0  # a flake reports its quantised weak echo (weather.py), no texture noise
        pts[:, 3] = np.clip(inten + inten_noise[idx], 0.0, 1.0)
        return pts, label
