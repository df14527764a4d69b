"""DESIGN.md's layers, held by parsing imports."""

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "activelo_dist"

FORBIDDEN = {
    "core": {"ray", "torch", "mlflow", "open3d", "pyarrow", "rich", "tqdm", "activelo_dist.data",
             "activelo_dist.model", "activelo_dist.pipeline", "activelo_dist.cli"},
    "data": {"ray", "torch", "mlflow", "rich", "tqdm", "activelo_dist.model", "activelo_dist.pipeline",
             "activelo_dist.cli"},
    "model": {"ray", "mlflow", "rich", "tqdm", "activelo_dist.pipeline", "activelo_dist.cli"},
    # the terminal is the surface's: pipeline reports progress fields (pipeline/progress.py), cli renders them
    "pipeline": {"rich", "tqdm", "activelo_dist.cli"},
}


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


def _violations(layer: str) -> list[str]:
    bad = []
    for f in sorted((PKG / layer).rglob("*.py")):
        for mod in imported_modules(f):
            for forb in FORBIDDEN[layer]:
                if mod == forb or mod.startswith(forb + "."):
                    bad.append(f"{f.relative_to(PKG)} imports {mod}")
    return bad


def test_core_is_pure():
    assert list((PKG / "core").glob("*.py")), "core/ is empty"
    assert _violations("core") == []


def test_data_has_no_ray_torch_mlflow():
    assert _violations("data") == []


def test_model_has_no_ray_or_mlflow():
    assert _violations("model") == []


def test_pipeline_does_not_draw_on_the_terminal():
    assert _violations("pipeline") == []


def test_checker_catches_a_violation(tmp_path):
    f = tmp_path / "x.py"
    f.write_text("import numpy\nfrom ray import data\nimport torch.nn as nn\n")
    assert {"ray", "torch.nn", "numpy"} <= imported_modules(f)
