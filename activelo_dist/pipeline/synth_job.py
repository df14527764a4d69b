"""Generate a synthetic pool: one Ray task per sequence, then ``catalog.parquet``.

``generate_pool(preset, out_dir, ...)`` is what ``activelo data synth`` and the active-loop driver
call. Sequences already complete on disk with the same spec are kept, so a killed or repeated
run only does the missing work; each task writes its sequence to a temp folder and renames it
into place (data/synth/generate.py), so no half sequence is ever taken for a finished one.
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import ray

from activelo_dist.config import DataConfig, RayConfig
from activelo_dist.data.catalog import make_catalog, write_catalog
from activelo_dist.data.synth.generate import TMP_DIR, generate_sequence, is_sequence_complete
from activelo_dist.data.synth.presets import GENERATOR_VERSION, PRESET_VERSIONS, SequenceSpec, build_preset
from activelo_dist.errors import ActiveLOError
from activelo_dist.pipeline.progress import ProgressSink
from activelo_dist.pipeline.ray_utils import init_ray

logger = logging.getLogger(__name__)

CATALOG_NAME = "catalog.parquet"


@ray.remote(num_cpus=1)
def _generate_task(spec: dict, out_root: str) -> dict:
    # One core per task: open3d raycasting on one thread (per-core figures, no oversubscription).
    return generate_sequence(SequenceSpec.model_validate(spec), out_root, nthreads=1)


class _Report:
    """One line per finished sequence in the log, and the same count to the progress sink."""

    def __init__(self, preset: str, total: int, sink: ProgressSink | None):
        self.preset, self.total, self.sink, self.done = preset, total, sink, 0
        self._send(detail="")

    def _send(self, **fields) -> None:
        if self.sink is not None:
            self.sink.update(phase="synth", preset=self.preset, seq_done=self.done, seq_total=self.total, **fields)

    def finished(self, sequence_id: str) -> None:
        self.done += 1
        logger.info("synth %d/%d sequences: %s", self.done, self.total, sequence_id)
        self._send(detail=sequence_id)


def _run_ray(specs: list[SequenceSpec], out_root: Path, workers: int, report: _Report,
             ray_cfg: RayConfig | None) -> dict[str, dict]:
    init_ray(ray_cfg or RayConfig(num_cpus=max(1, workers)))
    rows: dict[str, dict] = {}
    pending = list(specs)
    in_flight: dict = {}
    while pending or in_flight:
        while pending and len(in_flight) < max(1, workers):
            spec = pending.pop(0)
            in_flight[_generate_task.remote(spec.model_dump(mode="json"), str(out_root))] = spec
        done, _ = ray.wait(list(in_flight), num_returns=1)
        for ref in done:
            spec = in_flight.pop(ref)
            try:
                rows[spec.sequence_id] = ray.get(ref)
            except ray.exceptions.RayTaskError as exc:
                for ref_left in in_flight:
                    ray.cancel(ref_left)
                cause = getattr(exc, "cause", None)
                if isinstance(cause, ActiveLOError):
                    raise cause from None
                raise
            report.finished(spec.sequence_id)
    return rows


def select_specs(specs: list[SequenceSpec], only: list[str], preset_name: str) -> list[SequenceSpec]:
    """The specs whose split or sequence id is named in ``only`` (preset order); ConfigError naming
    any name that is neither a split nor a sequence of the preset."""
    from activelo_dist.data.catalog import SPLITS
    from activelo_dist.errors import ConfigError

    ids = {s.sequence_id for s in specs}
    unknown = [w for w in only if w not in SPLITS and w not in ids]
    if unknown:
        raise ConfigError(f"--only {', '.join(unknown)}: neither a split ({', '.join(SPLITS)}) nor a sequence of "
                          f"preset '{preset_name}' (its ids: {', '.join(sorted(ids)[:6])}{', …' if len(ids) > 6 else ''})")
    chosen = [s for s in specs if s.split in only or s.sequence_id in only]
    if not chosen:
        raise ConfigError(f"--only {', '.join(only)}: no sequence of preset '{preset_name}' is in it")
    return chosen


def generate_pool(
    preset_name: str,
    out_dir: str | Path,
    seed: int = 0,
    workers: int = 2,
    kitti_poses: str | Path | None = None,
    progress: ProgressSink | None = None,
    ray_cfg: RayConfig | None = None,
    in_process: bool = False,
    only: list[str] | None = None,
) -> Path:
    """Generate preset ``preset_name`` under ``out_dir`` (KITTI layout) and write its catalog.

    ``kitti_poses``: KITTI poses folder for presets that replay real trajectories (default
    ``DataConfig().kitti_poses``); a missing folder raises DataError naming --kitti-poses /
    data.kitti_poses. ``workers``: sequences generated at once (Ray tasks of one CPU each);
    ``in_process``: no Ray, one sequence after another in this process. ``only``: split names
    (pool, test, val) and sequence ids; just those sequences are generated and catalogued
    (``select_specs``). ``progress``: where the count of finished sequences goes (the console's
    feed, the driver's progress file); each one is also an INFO log line. Returns the catalog path.
    """
    if kitti_poses is None:
        kitti_poses = DataConfig().kitti_poses
    specs = build_preset(preset_name, seed=seed, kitti_poses=kitti_poses)
    if only:
        specs = select_specs(specs, only, preset_name)
    out_root = Path(out_dir).expanduser().resolve()
    out_root.mkdir(parents=True, exist_ok=True)
    shutil.rmtree(out_root / TMP_DIR, ignore_errors=True)  # leftovers of a killed run

    todo = [s for s in specs if not is_sequence_complete(out_root, s)]
    logger.info("preset %s (seed %d): %d sequences, %d already complete in %s", preset_name, seed, len(specs),
                len(specs) - len(todo), out_root)
    rows: dict[str, dict] = {}
    if todo:
        report = _Report(preset_name, len(todo), progress)
        if in_process:
            for spec in todo:
                rows[spec.sequence_id] = generate_sequence(spec, out_root, nthreads=0)
                report.finished(spec.sequence_id)
        else:
            rows.update(_run_ray(todo, out_root, workers, report, ray_cfg))
    for spec in specs:  # complete ones: the row comes from the files
        if spec.sequence_id not in rows:
            rows[spec.sequence_id] = generate_sequence(spec, out_root)
    table = make_catalog([rows[s.sequence_id] for s in specs])
    path = write_catalog(table, out_root / CATALOG_NAME)
    (out_root / "synth_preset.json").write_text(json.dumps(
        {"preset": preset_name, "seed": int(seed), "kitti_poses": str(kitti_poses), "generator_version": GENERATOR_VERSION,
         "preset_version": PRESET_VERSIONS.get(preset_name, ""), "sequences": [s.sequence_id for s in specs]}, indent=1))
    logger.info("wrote %s (%d sequences)", path, table.num_rows)
    return path


def check_pool_current(catalog_path: str | Path, preset_name: str) -> None:
    """A ConfigError when the pool beside ``catalog_path`` was generated from an older version of
    ``preset_name`` (or the generator): its ``synth_preset.json`` names the versions it was made
    with. A catalog without that file (not generated by ``data synth``) is not checked."""
    from activelo_dist.errors import ConfigError

    meta_path = Path(catalog_path).parent / "synth_preset.json"
    if not meta_path.is_file():
        return
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{meta_path}: not readable JSON ({exc})") from None
    if meta.get("preset") != preset_name:
        return  # another preset's pool given on purpose (data.catalog); nothing to compare
    found = (str(meta.get("generator_version", "unrecorded")), str(meta.get("preset_version", "unrecorded")))
    want = (GENERATOR_VERSION, PRESET_VERSIONS.get(preset_name, ""))
    if found != want:
        raise ConfigError(
            f"{meta_path}: pool of preset '{preset_name}' generator {found[0]} / preset version {found[1]}, "
            f"the code builds generator {want[0]} / preset version {want[1]}; generate it again "
            f"(activelo data synth --preset {preset_name} --out NEW_DIR) or use another storage.root")
