"""Pool validation: each defect in its own sequence, quarantined with the right reason."""

import json
import logging
import re
import shutil

import numpy as np
import pyarrow as pa
import pytest
from helpers import write_fake_sequence

from activelo_dist.data.catalog import make_catalog
from activelo_dist.data.validate import check_sequence, quarantine, validate_sequence, write_quarantine_report
from activelo_dist.errors import DataError

N = 5  # frames per fake sequence


def _scan(root, sid, frame):
    return root / "sequences" / sid / "velodyne" / f"{frame:06d}.bin"


def _poses(root, sid):
    return root / "poses" / f"{sid}.txt"


def _calib(root, sid):
    return root / "sequences" / sid / "calib.txt"


def _times(root, sid):
    return root / "sequences" / sid / "times.txt"


def _truncate(root, sid):
    p = _scan(root, sid, 2)
    p.write_bytes(p.read_bytes()[:-3])


def _empty(root, sid):
    _scan(root, sid, 1).write_bytes(b"")


def _all_nan(root, sid):
    np.full((100, 4), np.nan, dtype=np.float32).tofile(_scan(root, sid, 3))


def _bad_pose_line(root, sid):
    lines = _poses(root, sid).read_text().splitlines()
    lines[2] = " ".join(lines[2].split()[:11])
    _poses(root, sid).write_text("\n".join(lines) + "\n")


def _too_few_poses(root, sid):
    lines = _poses(root, sid).read_text().splitlines()
    _poses(root, sid).write_text("\n".join(lines[:-1]) + "\n")
    _times(root, sid).write_text("".join(f"{i / 10}\n" for i in range(N - 1)))  # keep times consistent


def _no_calib(root, sid):
    _calib(root, sid).unlink()


def _no_tr(root, sid):
    text = _calib(root, sid).read_text()
    _calib(root, sid).write_text("".join(line + "\n" for line in text.splitlines() if not line.startswith("Tr")))


def _non_monotonic(root, sid):
    t = [0.0, 0.1, 0.3, 0.2, 0.4]
    _times(root, sid).write_text("".join(f"{v}\n" for v in t))


def _times_count(root, sid):
    _times(root, sid).write_text("".join(f"{i / 10}\n" for i in range(N + 2)))


def _no_pose_file(root, sid):
    _poses(root, sid).unlink()


def _no_velodyne(root, sid):
    shutil.rmtree(root / "sequences" / sid / "velodyne")


# sequence id -> (defect, reason regex, frames written)
DEFECTS = {
    "bad_trunc": (_truncate, r"000002\.bin: size \d+ bytes is not a multiple of the point size", N),
    "bad_empty": (_empty, r"000001\.bin: empty scan file \(0 bytes\)", N),
    "bad_allnan": (_all_nan, r"000003\.bin: scan has no finite points", N),
    "bad_poseline": (_bad_pose_line, r"bad_poseline\.txt, line 3: expected 12 numbers \(3x4 pose\), found 11", N),
    "bad_fewposes": (_too_few_poses, r"000004\.bin: frame 4 has no pose", N),
    "bad_nocalib": (_no_calib, r"calib\.txt: calib file missing", N),
    "bad_notr": (_no_tr, r"calib\.txt: no 'Tr' entry", N),
    "bad_nonmono": (_non_monotonic, r"times\.txt: timestamps not strictly increasing at line 4", N),
    "bad_timescount": (_times_count, r"times\.txt: 7 timestamps for 5 poses", N),
    "bad_short": (None, r"1 pose\(s\); a sequence needs at least two frames", 1),
    # a test sequence needs its poses (a pool sequence does not: test_validate_poseless_pool)
    # a test sequence needs its poses (a pool sequence does not)
    "bad_noposes": (_no_pose_file, r"bad_noposes\.txt: pose file missing", N),
    "bad_novelodyne": (_no_velodyne, r"velodyne: velodyne folder missing", N),
}
GOOD = ["good_a", "good_b", "good_somenan"]


@pytest.fixture()
def pool(tmp_path):
    """Two clean sequences, one with a few NaN points (still good) and one per defect."""
    rows = []
    order = ["good_a", *DEFECTS, "good_b", "good_somenan"]
    for i, sid in enumerate(order):
        defect, _, n = DEFECTS.get(sid, (None, None, N))
        write_fake_sequence(tmp_path, sid, n_frames=n, n_points=200, seed=i)
        if defect is not None:
            defect(tmp_path, sid)
        rows.append({"sequence_id": sid, "root": str(tmp_path), "n_frames": n, "n_scans": n, "length_m": float(n - 1),
                     "scene": f"s{i}", "split": "test" if sid == "bad_noposes" else "pool"})
    pts = np.fromfile(_scan(tmp_path, "good_somenan", 2), dtype=np.float32).reshape(-1, 4)
    pts[:7, :3] = np.nan
    pts[7, 0] = np.inf
    pts.tofile(_scan(tmp_path, "good_somenan", 2))
    return tmp_path, make_catalog(rows)


def test_quarantine_keeps_exactly_the_good_ones(pool, caplog):
    root, catalog = pool
    with caplog.at_level(logging.WARNING):
        good, report = quarantine(catalog, strict=False, check_scans="all")
    assert sorted(good.column("sequence_id").to_pylist()) == sorted(GOOD)
    assert "scene" in good.column_names  # extra columns survive
    by_id = {r["sequence_id"]: r for r in report}
    assert set(by_id) == set(DEFECTS)
    for sid, (_, reason, _) in DEFECTS.items():
        r = by_id[sid]
        assert r["root"] == str(root)
        assert any(re.search(reason, x) for x in r["reasons"]), f"{sid}: {reason!r} not in {r['reasons']}"
    # The partly-NaN scan is a note, not a problem.
    assert "8 of 200 points are NaN/inf" in caplog.text


def test_problems_name_the_file_and_do_not_spill_over(pool):
    """Every problem names a file; a one-file defect gives one problem (a bad scan is not a pose problem)."""
    root, _ = pool
    for sid, (_, reason, _) in DEFECTS.items():
        problems = validate_sequence(root, sid, check_scans="all")
        assert any(re.search(reason, p) for p in problems), (sid, problems)
        for p in problems:
            assert str(root) in p or "catalog" in p, f"{sid}: problem does not name a file: {p}"
    for sid in GOOD:
        assert validate_sequence(root, sid, check_scans="all") == [], sid
    # one problem each for the single-file defects
    for sid in ["bad_trunc", "bad_empty", "bad_allnan", "bad_nocalib", "bad_notr", "bad_nonmono", "bad_timescount"]:
        assert len(validate_sequence(root, sid)) == 1, validate_sequence(root, sid)


def test_strict_raises_at_first_bad_sequence(pool):
    _, catalog = pool
    first_bad = next(s for s in catalog.column("sequence_id").to_pylist() if s not in GOOD)
    with pytest.raises(DataError, match=rf"sequence {first_bad} .*not usable: .*{DEFECTS[first_bad][1]}"):
        quarantine(catalog, strict=True, check_scans="all")
    clean = catalog.filter(pa.array([s in GOOD for s in catalog.column("sequence_id").to_pylist()]))
    good, report = quarantine(clean, strict=True)
    assert report == [] and good.num_rows == len(GOOD)


def test_duplicate_ids_still_rejected(pool):
    _, catalog = pool
    dup = pa.concat_tables([catalog, catalog.slice(0, 1)])
    with pytest.raises(DataError, match="duplicate sequence ids"):
        quarantine(dup, strict=False)


def test_stale_catalog_counts_are_a_problem(pool):
    root, catalog = pool
    ids = catalog.column("sequence_id").to_pylist()
    n_scans = [N + 3 if s == "good_a" else v for s, v in zip(ids, catalog.column("n_scans").to_pylist(), strict=True)]
    stale = catalog.set_column(catalog.column_names.index("n_scans"), "n_scans", pa.array(n_scans, pa.int64()))
    good, report = quarantine(stale, strict=False)
    assert "good_a" not in good.column("sequence_id").to_pylist()
    (row,) = [r for r in report if r["sequence_id"] == "good_a"]
    assert "5 scans but the catalog says n_scans=8" in row["reasons"][0]


def test_scan_check_modes(tmp_path):
    """'sample' still stats every scan (truncation anywhere) but reads only a few; 'none' reads nothing."""
    write_fake_sequence(tmp_path, "long", n_frames=30, n_points=50)
    p = _scan(tmp_path, "long", 13)
    p.write_bytes(p.read_bytes()[:-5])  # truncated, in the middle
    np.full((50, 4), np.nan, dtype=np.float32).tofile(_scan(tmp_path, "long", 17))  # all NaN, in the middle
    all_p = validate_sequence(tmp_path, "long", check_scans="all")
    sample_p = validate_sequence(tmp_path, "long", check_scans="sample", sample_size=4)
    none_p = validate_sequence(tmp_path, "long", check_scans="none")
    assert len(all_p) == 2 and any("000013.bin" in x for x in all_p) and any("000017.bin" in x for x in all_p)
    assert len(sample_p) == 1 and "000013.bin" in sample_p[0]
    assert none_p == []
    with pytest.raises(ValueError, match="check_scans"):
        validate_sequence(tmp_path, "long", check_scans="some")


def test_many_bad_scans_are_counted_not_all_listed(tmp_path):
    write_fake_sequence(tmp_path, "s", n_frames=12, n_points=20)
    for f in range(12):
        _scan(tmp_path, "s", f).write_bytes(b"")
    problems = validate_sequence(tmp_path, "s")
    assert len(problems) == 6 and "7 more bad scans" in problems[-1]


def test_missing_sequence_folder(tmp_path):
    rep = check_sequence(tmp_path, "ghost")
    assert not rep.ok and "sequence folder not found" in rep.problems[0]


def test_missing_times_is_only_a_note(tmp_path):
    write_fake_sequence(tmp_path, "s", n_frames=3, n_points=20)
    _times(tmp_path, "s").unlink()
    rep = check_sequence(tmp_path, "s")
    assert rep.ok and any("no times.txt" in n for n in rep.notes)


def test_report_written_as_json(pool, tmp_path):
    _, catalog = pool
    _, report = quarantine(catalog, strict=False)
    out = write_quarantine_report(report, tmp_path / "q" / "report.json")
    data = json.loads(open(out).read())
    assert data["n_quarantined"] == len(DEFECTS) == len(data["sequences"])
    assert data["sequences"] == report
    empty = write_quarantine_report([], tmp_path / "q" / "empty.json")
    assert json.loads(open(empty).read()) == {"n_quarantined": 0, "sequences": []}
