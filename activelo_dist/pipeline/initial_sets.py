"""The initial training set S_init of a run: ITSS (Eq. 10), random from the domain, or the full pool.

- ``itss_set``: the paper's ITSS program over the pool's trajectory features (activelo, srl, pil,
  random and oracle all start from it, so their round-0 models are one and the same);
- ``random_from_domain``: ``itss.u`` sequences drawn, seeded, from the pool sequences of
  ``itss.domain`` only (the paper's 9 % general-weather set; the ITSS ablation), never from the
  whole pool;
- ``full_pool``: every pool sequence (the 100 % row).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa

from activelo_dist.config import Config
from activelo_dist.data.catalog import Catalog
from activelo_dist.pipeline import protocol
from activelo_dist.pipeline.state import SelectionEntry


def full_pool(pool_ids: pa.Array) -> list[SelectionEntry]:
    return [SelectionEntry(s, 0, "full pool", None) for s in pool_ids.to_pylist()]


def random_from_domain(cfg: Config, catalog_path: Path, rng: np.random.Generator) -> list[SelectionEntry]:
    chosen = protocol.draw_from_domain(Catalog.read(catalog_path), cfg.itss.domain, cfg.itss.u, rng)
    return [SelectionEntry(s, 0, f"random init ({cfg.itss.domain})", None) for s in chosen]


def itss_set(cfg: Config, catalog_path: Path) -> list[SelectionEntry]:
    from activelo_dist.pipeline.itss import run_itss

    sel = run_itss(cfg, catalog_path, cfg.itss.u, cfg.root_path() / "itss" / "selection.json")
    return [SelectionEntry(s, 0, "itss", sel.scores.get(s)) for s in sel.selected]


def initial_set(cfg: Config, strategy, catalog_path: Path, pool_ids: pa.Array,
                rng: Callable[[], np.random.Generator]) -> list[SelectionEntry]:
    """S_init for ``strategy`` (``selects_all``: the full pool; not ``init_from_itss``: random from the domain)."""
    if strategy.selects_all:
        return full_pool(pool_ids)
    if not strategy.init_from_itss:
        return random_from_domain(cfg, catalog_path, rng())
    return itss_set(cfg, catalog_path)
