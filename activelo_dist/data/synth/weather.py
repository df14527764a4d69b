"""Snowfall as the LiDAR sees it: extinction, falling-snow echoes, dropout (docs/synth.md).

Quantities (R: snowfall rate in mm/h liquid-water equivalent; r: range in m):

* Extinction  ``alpha(R) = c R^b``  [1/m], c = 3.9e-3, b = 0.7: Koschmieder visibility
  ``V = 3.912 / alpha = 1.0 km * R^-0.7`` -- 1 km at 1 mm/h, 0.53 km at 2.5 mm/h, 0.32 km at 5 mm/h,
  matching the visibility classes of light/moderate/heavy snow (> 1 km, 0.5-1 km, < 0.4 km).
  Two-way transmittance of a return from range r: ``T(r) = exp(-2 alpha r)``; it scales both the
  detected power and the reported reflectance.
* Flakes: effective optical diameters D ~ exponential, mean D_m = 0.8 mm (so <D^2> = 2 D_m^2;
  fitted on WADS, see below). Large particles extinguish twice their geometric cross-section
  (Q_ext = 2), so the number density implied by the extinction is ``n(R) = alpha(R) / (2 * pi <D^2> / 4)``
  [1/m^3] (~1.9e3 m^-3 at 1 mm/h).
* A flake meets the beam when its centre passes within ``w(r) + D/2`` of the beam axis, with
  ``w(r) = w0 + r * theta / 2`` (exit radius w0, full divergence theta); it fills a fraction
  ``f = min(1, (D/2)^2 / w(r)^2)`` of the beam. Its echo is ``S_f = rho_f f T(r) O(r) C / r^2`` in
  the units of the detection threshold (``C = r_ref^2 / rho_ref``, S >= 1 detects, sensor.py), so it
  is detectable only if ``D >= D_det(r) = 2 w(r) sqrt(r^2 / (rho_f T(r) O(r) C))``.
* Receiver overlap ``O(r)`` (flake_overlap_start_m = 3, flake_overlap_full_m = 8): the receiver of
  a spinning LiDAR sees the transmitted beam only partly in the near field (biaxial optics), and
  short-range echoes are further suppressed by the receiver's recovery after the exit-window
  flash. O is 0 below ``r0`` = 3 m and rises as a smoothstep ``x^2 (3 - 2x)``, ``x = (r - r0) / (r1 - r0)``,
  to 1 at ``r1`` = 8 m. It is applied to flake echoes only, a simplification: hard surfaces at
  3-8 m return ~30-2000 times the threshold (pavement and brighter), so they stay detectable over
  nearly all of the rise, and clear-air scans stay exactly as they were. So, as with real
  sensors, no flakes are seen in the first ~3 m and most at 5-10 m: near flakes are blanked,
  far ones too small to detect.
* Along one ray, detectable flakes arrive as a Poisson process of rate
  ``h(r) = eta * n(R) * pi (w(r) + D_m/2)^2 * P(D >= D_det(r))``  [1/m],
  with ``P(D >= x) = exp(-x / D_m)``. ``eta`` (flake_detection_efficiency, 0.12) is the
  fraction of crossing flakes that register as a separate echo (pulse-width/multi-echo
  processing of real sensors rejects most).
  The first detectable flake on a ray is drawn by inverting the cumulative hazard ``H(r)``; its
  diameter is ``D_det(r) + Exp(D_m)`` (the exponential is memoryless).
* Reported intensity of a flake echo: its apparent reflectance ``rho_f f T(r) O(r)`` (0.2-2 % for
  almost all flakes, the beam being far wider than the flake), read as 0 below
  ``flake_intensity_floor`` = 0.025 (the intensity of echoes this close to the detection threshold
  is not resolved) and rounded down to ``flake_intensity_step`` = 0.01, one count of a
  Velodyne-style reflectivity scale (100 counts = white diffuse target). No additive intensity
  noise (that noise stands for surface texture). So ~97 % of flake echoes read 0, as in WADS.
* Calibration (calibration.py, benchmarks/science/snow_calibration.py, docs/synth.md): D_m, eta, r0, r1
  and the intensity floor are fitted so that heavy snow, taken as **5 mm/h** (visibility 0.33 km),
  reproduces WADS's labelled heavy-snow scans over several generated BENCH32 scans of suburban,
  urban and open scenes: falling snow ~5.5 % of the points, its range profile 0-2 / 2-5 / 5-10 /
  10-20 / 20-40 m = 0 / 17 / 74 / 8 / 0.3 %, intensity 0 for ~97 %. Light snow (1 mm/h) then
  gives ~2 % falling snow.
* Dropout: the sensor's own random dropout plus ``dropout_per_mm_h * R`` (window contamination,
  multiple scattering), capped at ``max_weather_dropout``. Detection of the surface itself then
  drops further with R through ``T(r)`` (sensor.py).
"""

from __future__ import annotations

import numpy as np

from activelo_dist.data.synth.presets import SensorSpec, WeatherSpec


def extinction_coefficient(rate_mm_h: float, c: float = 3.9e-3, b: float = 0.7) -> float:
    """alpha(R) = c R^b in 1/m (0 for R = 0)."""
    return float(c * rate_mm_h**b) if rate_mm_h > 0 else 0.0


def visibility_m(alpha: float) -> float:
    """Koschmieder meteorological visibility (5 % contrast) in m."""
    return float("inf") if alpha <= 0 else 3.912 / alpha


class SnowModel:
    """Per-sequence tables of the snow model; clear air when the rate is 0."""

    def __init__(self, weather: WeatherSpec, sensor: SensorSpec, dr: float = 0.02):
        self.rate = float(weather.rate)
        self.alpha = extinction_coefficient(self.rate, weather.extinction_c, weather.extinction_b)
        self.rho_f = float(weather.flake_reflectance)
        self.D_m = float(weather.flake_mean_diameter_mm) * 1e-3  # m
        self.C = sensor.ref_range_m**2 / sensor.ref_reflectance
        self.w0 = float(sensor.beam_radius_m)
        self.half_div = float(sensor.beam_divergence_mrad) * 1e-3 / 2.0
        self.dropout = min(weather.dropout_per_mm_h * self.rate, weather.max_weather_dropout)
        self.overlap_start = float(weather.flake_overlap_start_m)
        self.overlap_full = float(weather.flake_overlap_full_m)
        self.intensity_step = float(weather.flake_intensity_step)
        self.intensity_floor = float(weather.flake_intensity_floor)
        mean_D2 = 2.0 * self.D_m**2
        self.number_density = self.alpha / (2.0 * np.pi * mean_D2 / 4.0) if self.alpha > 0 else 0.0  # [1/m^3]
        r_lo = max(sensor.min_range_m, 0.05)
        r_hi = max(min(weather.flake_max_range_m, sensor.max_range_m), r_lo + dr)
        self.r = np.arange(r_lo, r_hi + dr, dr)  # [K]
        if self.number_density > 0 and weather.flake_detection_efficiency > 0:
            w = self.beam_radius(self.r)
            p_det = np.exp(-self.detectable_diameter(self.r) / self.D_m)
            h = weather.flake_detection_efficiency * self.number_density * np.pi * (w + self.D_m / 2) ** 2 * p_det
            self.H = np.concatenate([[0.0], np.cumsum(0.5 * (h[1:] + h[:-1]) * np.diff(self.r))])  # [K]
        else:
            self.H = np.zeros_like(self.r)

    @property
    def visibility_m(self) -> float:
        return visibility_m(self.alpha)

    def beam_radius(self, r: np.ndarray) -> np.ndarray:
        return self.w0 + np.asarray(r) * self.half_div

    def overlap(self, r: np.ndarray) -> np.ndarray:
        """Receiver overlap for flake echoes: 0 below ``overlap_start``, smoothstep to 1 at ``overlap_full``."""
        r = np.asarray(r, dtype=np.float64)
        if self.overlap_full <= self.overlap_start:
            return (r >= self.overlap_start).astype(np.float64)
        x = np.clip((r - self.overlap_start) / (self.overlap_full - self.overlap_start), 0.0, 1.0)
        return x * x * (3.0 - 2.0 * x)

    def transmittance(self, r: np.ndarray) -> np.ndarray:
        """Two-way transmittance exp(-2 alpha r)."""
        return np.exp(-2.0 * self.alpha * np.asarray(r))

    def detectable_diameter(self, r: np.ndarray) -> np.ndarray:
        """Smallest flake diameter (m) whose echo at range r reaches the detection threshold."""
        r = np.asarray(r, dtype=np.float64)
        gain = self.rho_f * self.transmittance(r) * self.overlap(r) * self.C
        with np.errstate(divide="ignore"):
            return 2.0 * self.beam_radius(r) * np.sqrt(r**2 / gain)  # inf where the overlap is 0

    def fill_fraction(self, D: np.ndarray, r: np.ndarray) -> np.ndarray:
        return np.minimum(1.0, (np.asarray(D) / 2.0) ** 2 / self.beam_radius(r) ** 2)

    def flake_signal(self, D: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Echo of a flake in threshold units (>= 1 is detectable without jitter)."""
        r = np.asarray(r)
        return self.rho_f * self.fill_fraction(D, r) * self.transmittance(r) * self.overlap(r) * self.C / r**2

    def flake_intensity(self, D: np.ndarray, r: np.ndarray) -> np.ndarray:
        """Reported reflectance of a flake echo in [0, 1]: ``rho_f f T O``, 0 below ``intensity_floor``,
        rounded down to steps of ``intensity_step``."""
        r = np.asarray(r)
        v = self.rho_f * self.fill_fraction(D, r) * self.transmittance(r) * self.overlap(r)
        v = np.where(v < self.intensity_floor, 0.0, v)
        if self.intensity_step > 0:
            v = np.floor(v / self.intensity_step) * self.intensity_step
        return np.clip(v, 0.0, 1.0)

    @property
    def expected_flakes_per_ray(self) -> float:
        return float(self.H[-1])

    def sample_flakes(self, n_rays: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """First detectable flake per ray: range (inf if none) and diameter (m). ``-> [N], [N]``."""
        r_f = np.full(n_rays, np.inf)
        D = np.zeros(n_rays)
        if self.H[-1] <= 0:
            return r_f, D
        e = rng.exponential(1.0, n_rays)  # Poisson process: first arrival at H(r) = e
        hit = e < self.H[-1]
        r_hit = np.interp(e[hit], self.H, self.r)
        r_f[hit] = r_hit
        D[hit] = self.detectable_diameter(r_hit) + rng.exponential(self.D_m, int(hit.sum()))
        return r_f, D
