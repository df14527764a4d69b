"""The snow model against real heavy snow (WADS): falling-snow share, range profile, intensity.

Heavy snow of the generator is 5 mm/h (calibration.HEAVY_SNOW_MM_H); its statistics over a
few generated BENCH32 scans (suburban, urban, open) must match those of the ten labelled WADS
scans within the tolerances below (docs/synth.md, "Calibration on WADS").
"""

from __future__ import annotations

import numpy as np
import pytest

from activelo_dist.data.synth.calibration import (
    HEAVY_SNOW_MM_H,
    LIGHT_SNOW_MM_H,
    WADS_COUNTS_PER_UNIT,
    bin_names,
    load_wads,
    snow_statistics,
    synthetic_snow_scans,
)

SHARE_TOL_PTS = 2.0  # falling-snow share of all points, percentage points
BIN_TOL_PTS = 8.0  # each of the first four range bins (0-2 / 2-5 / 5-10 / 10-20 m), percentage points
MIN_INTENSITY_ZERO_PCT = 90.0
MAX_LIGHT_SHARE_PCT = 3.0  # 1 mm/h
# The ten WADS scans' figures (../shared/data/wads/README.md): the generator is held to them even
# where the scans themselves are absent.
WADS_PUBLISHED = {"snow_share_pct": 5.5, "bin_0_2_pct": 0.0, "bin_2_5_pct": 16.9, "bin_5_10_pct": 74.4,
                  "bin_10_20_pct": 8.3, "snow_intensity_zero_pct": 98.0}


@pytest.fixture(scope="module")
def wads_stats(wads_root) -> dict:
    return snow_statistics(load_wads(wads_root), counts_per_unit=WADS_COUNTS_PER_UNIT)


@pytest.fixture(scope="module")
def heavy_stats() -> dict:
    scans = synthetic_snow_scans(HEAVY_SNOW_MM_H, seeds=(1,), n_scans=3, nthreads=1)
    return snow_statistics([(p, lab) for _, p, lab in scans])


def test_snow_statistics_on_a_known_scan():
    # 10 points: 4 falling snow at 1, 3, 7, 50 m (intensity 0, 0, 0.004, 0.2), 6 others.
    r = np.array([1.0, 3.0, 7.0, 50.0, 4.0, 4.0, 4.0, 4.0, 4.0, 4.0])
    pts = np.zeros((10, 4), np.float32)
    pts[:, 0] = r
    pts[4:, 2] = np.arange(6) * 0.1  # the six others are distinct points
    pts[:4, 3] = [0.0, 0.0, 0.004, 0.2]
    lab = np.array([110, 110, 110 | (7 << 16), 110, 40, 40, 40, 111, 111, 0], np.uint32)  # instance bits ignored
    st = snow_statistics([(pts, lab)])
    assert st["snow_share_pct"] == pytest.approx(40.0)
    assert [st[f"{n}_pct"] for n in bin_names()] == pytest.approx([25.0, 25.0, 25.0, 0.0, 0.0, 25.0])
    assert st["snow_intensity_zero_pct"] == pytest.approx(75.0)  # 0.004 x 100 counts rounds to 0
    # The same intensities stored as counts read alike with counts_per_unit=1.
    pts_c = pts.copy()
    pts_c[:, 3] *= 100.0
    assert snow_statistics([(pts_c, lab)], counts_per_unit=1.0)["snow_intensity_zero_pct"] == pytest.approx(75.0)
    # Duplicated rows count once with dedupe.
    dup = (np.vstack([pts, pts[4:]]), np.concatenate([lab, lab[4:]]))
    assert snow_statistics([dup])["snow_share_pct"] == pytest.approx(25.0)
    assert snow_statistics([dup], dedupe=True)["snow_share_pct"] == pytest.approx(40.0)


def _check_against(w: dict, s: dict) -> None:
    assert abs(s["snow_share_pct"] - w["snow_share_pct"]) <= SHARE_TOL_PTS, (s["snow_share_pct"], w["snow_share_pct"])
    for n in bin_names()[:4]:
        assert abs(s[f"{n}_pct"] - w[f"{n}_pct"]) <= BIN_TOL_PTS, (n, s[f"{n}_pct"], w[f"{n}_pct"])
    assert s["bin_0_2_pct"] == 0.0, "the receiver overlap blanks flake echoes within 2 m"
    assert s["bin_5_10_pct"] > 50.0, "most flakes at 5-10 m, as in WADS"
    assert w["snow_intensity_zero_pct"] >= MIN_INTENSITY_ZERO_PCT
    assert s["snow_intensity_zero_pct"] >= MIN_INTENSITY_ZERO_PCT


def test_heavy_snow_matches_published_wads_figures(heavy_stats):
    _check_against(WADS_PUBLISHED, heavy_stats)


def test_heavy_snow_matches_wads_scans(wads_stats, heavy_stats):
    w = wads_stats
    assert w["n_scans"] == 10
    for k, v in WADS_PUBLISHED.items():  # the README's figures are what the scans give
        assert w[k] == pytest.approx(v, abs=1.0), k
    _check_against(w, heavy_stats)


def test_light_snow_share_is_a_few_percent():
    scans = synthetic_snow_scans(LIGHT_SNOW_MM_H, seeds=(1,), n_scans=2, nthreads=1)
    st = snow_statistics([(p, lab) for _, p, lab in scans])
    assert 0.0 < st["snow_share_pct"] <= MAX_LIGHT_SHARE_PCT, st["snow_share_pct"]
