import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from activelo_dist.data.catalog import (
    build_catalog,
    make_catalog,
    read_catalog,
    summarize_catalog,
    write_catalog,
)
from activelo_dist.errors import DataError
from tests.helpers import write_fake_sequence


def test_real_kitti_catalog(kitti_root, tmp_path):
    table = build_catalog(kitti_root)
    d = table.to_pydict()
    assert d["sequence_id"] == [f"{i:02d}" for i in range(11)]
    assert d["n_frames"] == [4541, 1101, 4661, 801, 271, 2761, 1101, 1101, 4071, 1591, 1201]
    assert d["n_scans"] == [5] * 11
    # KITTI 00 is ~3.7 km long
    assert 3600 < d["length_m"][0] < 3800
    p = write_catalog(table, tmp_path / "k.parquet")
    back = read_catalog(p)
    assert back.to_pydict() == d
    text = summarize_catalog(back)
    assert "11 sequences" in text and "4541" in text


def test_duplicate_ids_rejected(tmp_path):
    rows = [dict(sequence_id="a", root="/r", n_frames=3, n_scans=3, length_m=2.0)] * 2
    with pytest.raises(DataError, match=r"duplicate sequence ids \['a'\]"):
        make_catalog(rows)
    t = pa.table({k: [v, v] for k, v in make_catalog(rows[:1]).to_pylist()[0].items()})
    pq.write_table(t, tmp_path / "dup.parquet")
    with pytest.raises(DataError, match=r"dup\.parquet: duplicate sequence ids"):
        read_catalog(tmp_path / "dup.parquet")


def test_schema_checked_on_read(tmp_path):
    pq.write_table(pa.table({"sequence_id": ["a"], "root": ["/r"]}), tmp_path / "c.parquet")
    with pytest.raises(DataError, match=r"c\.parquet: missing catalog columns \['domain'"):
        read_catalog(tmp_path / "c.parquet")
    row = make_catalog([dict(sequence_id="a", root="/r", n_frames=3, n_scans=3, length_m=2.0)]).to_pydict()
    row["n_frames"] = ["three"]
    pq.write_table(pa.table(row), tmp_path / "t.parquet")
    with pytest.raises(DataError, match="column 'n_frames' must be int64"):
        read_catalog(tmp_path / "t.parquet")
    with pytest.raises(DataError, match="unknown split"):
        make_catalog([dict(sequence_id="a", root="/r", n_frames=3, n_scans=3, length_m=2.0, split="train")])


def test_val_split_is_a_split_of_its_own():
    from activelo_dist.data.catalog import Catalog

    rows = [dict(sequence_id=s, root="/r", n_frames=3, n_scans=3, length_m=2.0, split=sp, group="dynamic")
            for s, sp in (("p", "pool"), ("t", "test"), ("v", "val"))]
    cat = Catalog(make_catalog(rows), "mem")
    assert [r["sequence_id"] for r in cat.split("val").rows()] == ["v"]
    assert [r["sequence_id"] for r in cat.split("test").rows()] == ["t"]
    assert cat.pool_ids().to_pylist() == ["p"]


def test_extra_columns_kept(tmp_path):
    t = make_catalog([dict(sequence_id="a", root="/r", n_frames=3, n_scans=3, length_m=2.0, scene="urban")])
    back = read_catalog(write_catalog(t, tmp_path / "c.parquet"))
    assert back.column("scene").to_pylist() == ["urban"]


def test_catalog_of_written_pool(tmp_path):
    write_fake_sequence(tmp_path, "x1", n_frames=4)
    write_fake_sequence(tmp_path, "x2", n_frames=6)
    t = build_catalog(tmp_path, split="test", group="g")
    assert t.column("n_frames").to_pylist() == [4, 6]
    assert t.column("length_m").to_pylist() == pytest.approx([3.0, 5.0])
    assert set(t.column("split").to_pylist()) == {"test"}
    with pytest.raises(DataError, match="not a KITTI odometry root"):
        build_catalog(tmp_path / "sequences")


def test_catalog_type_answers_splits_domains_and_ids(tmp_path):
    from activelo_dist.data.catalog import Catalog, write_catalog_shards

    base = dict(root="/r", n_frames=3, n_scans=3, length_m=2.0)
    rows = [dict(sequence_id="k0", domain="general", **base), dict(sequence_id="s0", domain="snowy", **base),
            dict(sequence_id="s1", domain="snowy", **base), dict(sequence_id="t0", split="test", group="snowy_1", **base)]
    folder = tmp_path / "shards"
    write_catalog_shards(make_catalog(rows), folder, rows_per_shard=2)
    cat = Catalog.read(folder)  # a folder of shards reads like one file
    assert len(cat) == 4
    assert cat.pool_ids().to_pylist() == ["k0", "s0", "s1"]
    assert cat.pool().domain("snowy").ids() == ["s0", "s1"]
    assert cat.count("pool") == 3 and cat.count("pool", "general") == 1
    assert cat.has_split("test") and not cat.has_split("val")
    assert [r["group"] for r in cat.split("test").rows()] == ["snowy_1"]
    assert len(cat.split("val")) == 0
    with pytest.raises(DataError, match=r"shards: no sequences with split == 'val'"):
        cat.split("val", required=True)
    # an in-memory table is validated like a file
    with pytest.raises(DataError, match="missing catalog columns"):
        Catalog(pa.table({"sequence_id": ["a"]}), "mine")
