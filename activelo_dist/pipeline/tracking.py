"""MLflow logging of the driver: one run per strategy × seed, a step per round, artifacts per round.

Uses ``MlflowClient`` with explicit run ids (no global active run), so the driver actor and the
rank-0 training worker can log to the same run without stepping on each other.
"""

from __future__ import annotations

import json
import logging
import math
import tempfile
from pathlib import Path

from activelo_dist.config import Config, flat_params

logger = logging.getLogger(__name__)


def get_client(cfg: Config):
    from mlflow.tracking import MlflowClient

    return MlflowClient(tracking_uri=cfg.mlflow_uri())


def get_or_create_experiment(client, name: str, artifact_root: Path | None = None) -> str:
    exp = client.get_experiment_by_name(name)
    if exp is not None:
        return exp.experiment_id
    kwargs = {}
    if artifact_root is not None:
        kwargs["artifact_location"] = (artifact_root / name).resolve().as_uri()
    return client.create_experiment(name, **kwargs)


class Tracker:
    def __init__(self, cfg: Config, state, save_state):
        self.cfg = cfg
        self.state = state
        self._save_state = save_state
        self.enabled = cfg.tracking.enabled
        self._client = None

    @property
    def client(self):
        if self._client is None:
            self._client = get_client(self.cfg)
        return self._client

    def start(self, strategy: str, seed: int) -> str | None:
        if not self.enabled:
            return None
        if self.state.mlflow_run_id:
            return self.state.mlflow_run_id
        artifact_root = None
        if self.cfg.mlflow_uri().startswith("sqlite:"):
            artifact_root = self.cfg.root_path() / "mlartifacts"
        exp_id = get_or_create_experiment(self.client, self.cfg.tracking.experiment, artifact_root)
        run = self.client.create_run(exp_id, run_name=self.state.run_name,
                                     tags={"strategy": strategy, "seed": str(seed), "activelo.kind": "loop"})
        self.state.mlflow_run_id = run.info.run_id
        self._save_state()
        params = flat_params(self.cfg)
        from mlflow.entities import Param

        items = [Param(k, str(v)[:6000]) for k, v in params.items()]
        items += [Param("strategy", strategy), Param("seed", str(seed))]
        for i in range(0, len(items), 100):
            self.client.log_batch(run.info.run_id, params=items[i:i + 100])
        return run.info.run_id

    def log_round(self, r: int, metrics: dict) -> None:
        if not self.enabled:
            return
        import time

        from mlflow.entities import Metric

        ts = int(time.time() * 1000)
        ms = [Metric(k, float(v), ts, r) for k, v in metrics.items()
              if v is not None and isinstance(v, (int, float)) and math.isfinite(float(v))]
        if ms:
            self.client.log_batch(self.state.mlflow_run_id, metrics=ms)

    def log_selection(self, r: int, entries: list[dict]) -> None:
        if not self.enabled:
            return
        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / "selected.json"
            p.write_text(json.dumps(entries, indent=1))
            self.client.log_artifact(self.state.mlflow_run_id, str(p), f"round{r:02d}")

    def log_artifact(self, path: Path, artifact_path: str) -> None:
        if self.enabled and Path(path).exists():
            self.client.log_artifact(self.state.mlflow_run_id, str(path), artifact_path or None)

    def log_artifacts(self, path: Path, artifact_path: str) -> None:
        if self.enabled and Path(path).is_dir():
            self.client.log_artifacts(self.state.mlflow_run_id, str(path), artifact_path)

    def finish(self, run_dir: Path, checkpoint: str | None) -> None:
        if not self.enabled:
            return
        run_id = self.state.mlflow_run_id
        self.client.log_artifact(run_id, str(Path(run_dir) / "state.json"), "final")
        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / "selected_final.json"
            p.write_text(json.dumps(self.state.selected_json(), indent=1))
            self.client.log_artifact(run_id, str(p), "final")
        if checkpoint and Path(checkpoint).is_dir():
            self.client.log_artifacts(run_id, str(checkpoint), "final/model")
        self.client.set_terminated(run_id, "FINISHED")


def log_baseline(cfg: Config, method: str, metrics: dict, result_path: Path) -> str | None:
    """One MLflow run per classical baseline of the experiment (tag ``activelo.kind = baseline``);
    an existing run of the same method and result is kept (a resumed job logs nothing twice)."""
    if not cfg.tracking.enabled:
        return None
    import time

    from mlflow.entities import Metric, Param

    client = get_client(cfg)
    artifact_root = cfg.root_path() / "mlartifacts" if cfg.mlflow_uri().startswith("sqlite:") else None
    exp_id = get_or_create_experiment(client, cfg.tracking.experiment, artifact_root)
    found = client.search_runs([exp_id], filter_string=f"tags.`activelo.kind` = 'baseline' and tags.method = '{method}'",
                               max_results=10)
    for run in found:
        if run.data.params.get("result") == str(result_path) and run.info.status == "FINISHED":
            return run.info.run_id
    run = client.create_run(exp_id, run_name=f"baseline-{method}",
                            tags={"activelo.kind": "baseline", "method": method, "strategy": method})
    ts = int(time.time() * 1000)
    ms = [Metric(k, float(v), ts, 0) for k, v in metrics.items() if v is not None and math.isfinite(float(v))]
    client.log_batch(run.info.run_id, metrics=ms, params=[Param("method", method), Param("result", str(result_path))])
    client.log_artifact(run.info.run_id, str(result_path), "")
    client.set_terminated(run.info.run_id, "FINISHED")
    return run.info.run_id
