"""`activelo compare --by-scene`: evaluation JSONs side by side by group, scene type and sequence."""

from __future__ import annotations

import json
from pathlib import Path

import typer

BY_SCENE_FILES = ("by_scene.md", "by_scene.json")


def by_scene_command(out: Path, results: list[Path], catalog: Path | None, runs_dir: Path, baselines_dir: Path,
                     force: bool) -> None:
    from activelo_dist.data.outputs import atomic_write_text, claim_folder, write_json
    from activelo_dist.errors import DataError
    from activelo_dist.pipeline.by_scene import by_scene, catalog_of, default_inputs, read_result, scene_table

    claim_folder(out, "activelo compare", force=force, files=BY_SCENE_FILES, accept=["activelo run"])
    inputs: list[tuple[Path, str | None]] = [(p, None) for p in results] if results else \
        default_inputs(runs_dir, baselines_dir)
    if not inputs:
        raise DataError(f"compare --by-scene: no evaluation JSONs in {baselines_dir} or the run folders of "
                        f"{runs_dir}; pass --results FILE")
    res = [read_result(p, label) for p, label in inputs]
    cat = catalog if catalog is not None else Path(catalog_of(res))
    text, cells = by_scene(res, scene_table(cat))
    atomic_write_text(Path(out) / "by_scene.md", text + "\n")
    write_json(Path(out) / "by_scene.json", {"catalog": str(cat), "inputs": [str(p) for p, _ in inputs], **cells},
               "activelo compare")
    typer.echo(text)
    typer.echo(json.dumps(cells))
