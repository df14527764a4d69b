"""Cluster surface: manifests parse, pin the same Ray as pyproject, name files that exist, leak no secrets."""

import re
import shlex
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import yaml

from activelo_dist.config import load_config

REPO = Path(__file__).resolve().parents[1]
DEPLOY = REPO / "deploy"
JOBS = ["active_loop", "generate_pool", "select_itss", "score", "evaluate", "smoke"]


def ray_pin() -> str:
    deps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    (ray_dep,) = [d for d in deps if re.match(r"ray(\[|=)", d)]
    m = re.fullmatch(r"ray\[[^\]]*\]==(\d+\.\d+\.\d+)", ray_dep.replace(" ", ""))
    assert m, f"ray must be pinned exactly in pyproject.toml, found {ray_dep!r}"
    return m.group(1)


def yaml_docs(path: Path) -> list[dict]:
    return [d for d in yaml.safe_load_all(path.read_text()) if d is not None]


def manifests() -> dict[Path, list[dict]]:
    out = {}
    for p in sorted(DEPLOY.glob("*.yaml")):
        docs = yaml_docs(p)
        if any(isinstance(d, dict) and "apiVersion" in d for d in docs):
            out[p] = docs
    return out


def ray_resources() -> list[tuple[Path, dict]]:
    return [(p, d) for p, docs in manifests().items() for d in docs if d["apiVersion"].startswith("ray.io/")]


def cluster_specs() -> list[tuple[str, dict]]:
    out = []
    for p, d in ray_resources():
        spec = d["spec"]["rayClusterSpec"] if d["kind"] == "RayJob" else d["spec"]
        out.append((f"{p.name}:{d['kind']}", spec))
    return out


def walk(obj, key=None):
    """Yield (key, value) for every mapping entry in a nested YAML structure."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield k, v
            yield from walk(v, k)
    elif isinstance(obj, list):
        for v in obj:
            yield from walk(v, key)


def all_dicts(obj):
    if isinstance(obj, dict):
        yield obj
        for v in obj.values():
            yield from all_dicts(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from all_dicts(v)


def images_in(obj) -> list[str]:
    return [v for k, v in walk(obj) if k == "image"]


def containers(pod_template: dict) -> list[dict]:
    return pod_template["spec"]["containers"]


def pod_templates(spec: dict) -> list[tuple[str, dict]]:
    out = [("head", spec["headGroupSpec"]["template"])]
    out += [(g["groupName"], g["template"]) for g in spec["workerGroupSpecs"]]
    return out


# ---------------------------------------------------------------------------------------------
def test_pyproject_pins_ray():
    assert re.fullmatch(r"\d+\.\d+\.\d+", ray_pin())


def test_manifests_parse_and_have_required_keys():
    found = {d["kind"] for _, d in ray_resources()}
    assert {"RayCluster", "RayJob"} <= found, found
    for p, d in ray_resources():
        assert d["apiVersion"] == "ray.io/v1", p
        assert d["metadata"]["name"], p
        if d["kind"] == "RayJob":
            assert d["spec"]["entrypoint"] and "rayVersion" in d["spec"]["rayClusterSpec"], p
        else:
            assert "rayVersion" in d["spec"], p
    for name, spec in cluster_specs():
        assert spec["headGroupSpec"]["template"]["spec"]["containers"], name
        assert {g["groupName"] for g in spec["workerGroupSpecs"]} >= {"cpu", "gpu"}, name


def test_ray_version_and_image_tags_match_pyproject():
    pin = ray_pin()
    version_token = re.compile(rf"(?<![\d.]){re.escape(pin)}(?![\d.])")
    images = []
    for name, spec in cluster_specs():
        assert str(spec["rayVersion"]) == pin, f"{name}: rayVersion {spec['rayVersion']} != pyproject ray=={pin}"
    for p, docs in manifests().items():
        images += [(p.name, i) for d in docs for i in images_in(d)]
    images += [("cluster-launcher.yaml", i) for i in images_in(yaml_docs(DEPLOY / "cluster-launcher.yaml"))]
    froms = re.findall(r"^ARG RAY_IMAGE=(\S+)|^FROM (\S+)", (DEPLOY / "Dockerfile").read_text(), flags=re.M)
    images += [("Dockerfile", a or b) for a, b in froms if not (a or b).startswith("$")]
    assert len(images) >= 5, images
    for where, image in images:
        repo, _, tag = image.rpartition(":")
        assert repo and tag, f"{where}: image {image!r} has no tag"
        assert version_token.search(tag), f"{where}: image {image!r} is not tagged with Ray {pin}"
        if repo.endswith("rayproject/ray"):
            assert tag.startswith(pin), f"{where}: {image!r} must be rayproject/ray:{pin}[-…]"


def test_entrypoints_and_configs_named_by_manifests_exist_and_load():
    named = []
    for p, d in ray_resources():
        if d["kind"] == "RayJob":
            named.append((p.name, d["spec"]["entrypoint"]))
    launcher = (DEPLOY / "cluster-launcher.yaml").read_text() + (DEPLOY / "README.md").read_text()
    named += [("launcher/README", m) for m in re.findall(r"python (jobs/\w+\.py[^\n\\`|]*)", launcher)]
    assert named
    for where, cmd in named:
        args = shlex.split(cmd.removeprefix("python "))
        if args[0] == "python":
            args = args[1:]
        script = REPO / args[0]
        assert script.is_file(), f"{where}: entrypoint {args[0]} not in the repo"
        configs = [args[i + 1] for i, a in enumerate(args) if a == "--config"]
        assert configs or where == "launcher/README", f"{where}: no --config in {cmd!r}"
        for c in configs:
            assert (REPO / c).is_file(), f"{where}: config {c} not in the repo"
            load_config([REPO / c])


def test_cluster_config_points_at_shared_storage_and_joins_the_cluster():
    cfg = load_config([REPO / "configs" / "cluster.yaml"])
    assert cfg.ray.address == "auto"
    assert cfg.data.synth_preset == "benchmark"
    mounts = set()
    for _, spec in cluster_specs():
        for _, tpl in pod_templates(spec):
            for c in containers(tpl):
                mounts |= {m["mountPath"] for m in c.get("volumeMounts", [])}
    assert any(cfg.storage.root.startswith(m + "/") for m in mounts), (cfg.storage.root, mounts)


def test_every_ray_container_has_token_auth_from_a_secret_and_shared_storage():
    for name, spec in cluster_specs():
        for group, tpl in pod_templates(spec):
            for c in containers(tpl):
                env = {e["name"]: e for e in c.get("env", [])}
                assert env["RAY_AUTH_MODE"]["value"] == "token", f"{name}/{group}: token auth off"
                ref = env["RAY_AUTH_TOKEN"]["valueFrom"]["secretKeyRef"]
                assert ref["name"] and ref["key"], f"{name}/{group}"
                assert "value" not in env["RAY_AUTH_TOKEN"], f"{name}/{group}: inline token"
                assert {"configMapRef": {"name": "activelo-env"}} in c["envFrom"], f"{name}/{group}: no MLflow URI"
                assert any(m["mountPath"] == "/mnt/activelo" for m in c["volumeMounts"]), f"{name}/{group}"
                assert c["resources"]["requests"] and c["resources"]["limits"], f"{name}/{group}"
            vols = tpl["spec"]["volumes"]
            assert any(v.get("persistentVolumeClaim", {}).get("claimName") == "activelo-shared" for v in vols)
        gpu = next(g for g in spec["workerGroupSpecs"] if g["groupName"] == "gpu")
        res = containers(gpu["template"])[0]["resources"]
        assert int(res["limits"]["nvidia.com/gpu"]) >= 1 and res["requests"]["nvidia.com/gpu"] == res["limits"]["nvidia.com/gpu"]
        cpu = next(g for g in spec["workerGroupSpecs"] if g["groupName"] == "cpu")
        assert "nvidia.com/gpu" not in containers(cpu["template"])[0]["resources"]["limits"]
    for _, d in ray_resources():
        if d["kind"] == "RayJob":
            env = {e["name"]: e for e in containers(d["spec"]["submitterPodTemplate"])[0]["env"]}
            assert env["RAY_AUTH_MODE"]["value"] == "token" and "secretKeyRef" in env["RAY_AUTH_TOKEN"]["valueFrom"]


def test_no_public_exposure():
    for p, docs in manifests().items():
        for d in docs:
            for k, v in walk(d):
                assert not (k in ("type", "serviceType") and v in ("LoadBalancer", "NodePort")), f"{p.name}: {k}: {v}"
            assert d["kind"] not in ("Ingress", "Service") or d["spec"].get("type", "ClusterIP") == "ClusterIP"
    for name, spec in cluster_specs():
        assert spec["headGroupSpec"].get("serviceType", "ClusterIP") == "ClusterIP", name
    launcher = yaml_docs(DEPLOY / "cluster-launcher.yaml")[0]
    head = " ".join(launcher["head_start_ray_commands"])
    assert "--dashboard-host=127.0.0.1" in head and "RAY_AUTH_MODE=token" in head
    assert all("RAY_AUTH_MODE=token" in c for c in launcher["worker_start_ray_commands"] if "ray start" in c)
    assert "RAY_AUTH_MODE=disabled" not in "".join(p.read_text() for p in DEPLOY.iterdir() if p.is_file())


def test_dockerfile_installs_like_the_readme():
    text = (DEPLOY / "Dockerfile").read_text()
    run_lines = [line for line in text.splitlines() if line.startswith("RUN ")]
    assert any("bash scripts/install.sh" in line for line in run_lines), run_lines
    assert re.search(r"^COPY .*\. ", text, flags=re.M), "the Dockerfile must COPY the repo"
    assert not any(re.search(r"pip install", line) for line in run_lines), "install only through scripts/install.sh"
    readme = REPO / "README.md"
    if readme.is_file():
        assert "scripts/install.sh" in readme.read_text(), "README must install via scripts/install.sh too"
    assert "scripts/install.sh" in (REPO / ".ci" / "run").read_text()
    ignore = (DEPLOY / "Dockerfile.dockerignore").read_text().split()
    assert {"runs", "mlruns", ".git"} <= set(ignore)


def test_runtime_env_excludes_outputs():
    env = yaml_docs(DEPLOY / "runtime_env.yaml")[0]
    assert env["working_dir"] == "."
    for must in ["runs/", "mlruns/", "*.parquet", ".git/", "**/__pycache__/"]:
        assert must in env["excludes"], must
    for p, d in ray_resources():
        if d["kind"] == "RayJob":
            rj = yaml.safe_load(d["spec"]["runtimeEnvYAML"])
            assert {"runs/", "mlruns/"} <= set(rj["excludes"]), p


# ---------------------------------------------------------------------------------------------
# secrets
# ---------------------------------------------------------------------------------------------
SECRET_KEY = re.compile(r"(password|passwd|secret|token|api[_-]?key|access[_-]?key|credential)", re.I)
SECRET_TEXT = [
    re.compile(r"AKIA[0-9A-Z]{16}"),
    re.compile(r"-----BEGIN [A-Z ]*PRIVATE KEY-----"),
    re.compile(r"(?i)(password|passwd|secret|token)[\"']?\s*[:=]\s*[\"']?[A-Za-z0-9+/_\-]{12,}"),
    re.compile(r"(?i)(ghp|gho|xox[bp]|sk)[-_][A-Za-z0-9]{20,}"),
]
# YAML keys whose value names a Secret (or an env var), never holds one
REFERENCE_KEYS = {"secretName", "secretKeyRef", "secretRef", "name", "key", "ssh_private_key", "claimName"}


def secret_findings(path: Path) -> list[str]:
    text = path.read_text()
    bad = [f"{path.name}: {m.group(0)[:40]!r}" for rx in SECRET_TEXT for m in rx.finditer(text)]
    if path.suffix in (".yaml", ".yml"):
        for doc in yaml_docs(path):
            if isinstance(doc, dict) and doc.get("kind") == "Secret" and (doc.get("data") or doc.get("stringData")):
                bad.append(f"{path.name}: a Secret with inline data")
            for k, v in walk(doc):
                if isinstance(k, str) and SECRET_KEY.search(k) and k not in REFERENCE_KEYS and isinstance(v, str | int) \
                        and str(v).strip() and not str(v).startswith(("~/", "/", "$")):  # a path or ${VAR}: a reference
                    bad.append(f"{path.name}: {k}: {str(v)[:20]!r}")
            for d in all_dicts(doc):
                if isinstance(d.get("name"), str) and SECRET_KEY.search(d["name"]) and "value" in d:
                    bad.append(f"{path.name}: env {d['name']} has an inline value")
    return bad


def test_no_secret_literals_in_deploy_and_configs():
    files = [p for p in DEPLOY.rglob("*") if p.is_file()] + sorted((REPO / "configs").glob("*.yaml"))
    files += [REPO / "docs" / "cluster.md"] if (REPO / "docs" / "cluster.md").is_file() else []
    assert len(files) > 5
    bad = [b for f in files for b in secret_findings(f)]
    assert bad == [], bad


@pytest.mark.parametrize(
    "planted",
    [
        "env:\n  - name: MLFLOW_TRACKING_PASSWORD\n    value: hunter2hunter2\n",
        "storage:\n  aws_secret_access_key: abcdEFGHijklMNOPqrst\n",
        "apiVersion: v1\nkind: Secret\nmetadata: {name: x}\nstringData:\n  auth_token: abc\n",
        "# export AWS_ACCESS_KEY_ID=AKIAABCDEFGHIJKLMNOP\nx: 1\n",
        "env:\n  - name: RAY_AUTH_TOKEN\n    value: \"0123456789abcdef0123\"\n",
    ],
)
def test_secret_scanner_catches_planted_secrets(tmp_path, planted):
    p = tmp_path / "planted.yaml"
    p.write_text(planted)
    assert secret_findings(p), planted


def test_secret_scanner_accepts_references(tmp_path):
    p = tmp_path / "ok.yaml"
    p.write_text(
        "env:\n  - name: RAY_AUTH_TOKEN\n    valueFrom:\n      secretKeyRef: {name: activelo-ray-token, key: auth_token}\n"
        "envFrom:\n  - secretRef: {name: activelo-mlflow-credentials, optional: true}\n"
    )
    assert secret_findings(p) == []


# ---------------------------------------------------------------------------------------------
# jobs
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("job", JOBS)
def test_job_entrypoints_parse_common_args(job):
    r = subprocess.run([sys.executable, str(REPO / "jobs" / f"{job}.py"), "--help"], capture_output=True, text=True,
                       timeout=60, cwd=REPO)
    assert r.returncode == 0, r.stderr
    assert "--config" in r.stdout and "--set" in r.stdout
    assert len((REPO / "jobs" / f"{job}.py").read_text().splitlines()) <= 40, "job scripts stay thin"


def test_smoke_job_prints_one_json_line_and_fails_cleanly(tmp_path):
    import json

    env_root = tmp_path / "runs"
    r = subprocess.run([sys.executable, "jobs/smoke.py", "--config", "configs/quickstart.yaml",
                        "--set", f"storage.root={env_root}", "--set", "itss.u=3"],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["config"]["storage"]["root"] == str(env_root) and out["config"]["itss"]["u"] == 3
    afile = tmp_path / "afile"
    afile.write_text("x")
    r = subprocess.run([sys.executable, "jobs/smoke.py", "--set", f"storage.root={afile / 'sub'}"],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 1 and r.stdout == ""
    assert r.stderr.strip().splitlines()[-1].startswith("error: preflight failed: storage.root")
    r = subprocess.run([sys.executable, "jobs/smoke.py", "--set", "train.nope=1"], capture_output=True, text=True,
                       timeout=60, cwd=REPO)
    assert r.returncode == 1 and "unknown key 'train.nope'" in r.stderr


def test_score_job_leaves_out_selected_sequences(tmp_path):
    import json

    sys.path.insert(0, str(REPO / "jobs"))
    try:
        from _common import unselected_pool_ids
    finally:
        sys.path.remove(str(REPO / "jobs"))
    from activelo_dist.data.catalog import make_catalog, write_catalog

    rows = [{"sequence_id": f"s{i}", "root": str(tmp_path), "n_frames": 3, "n_scans": 3, "length_m": 2.0,
             "split": "test" if i == 4 else "pool"} for i in range(5)]
    cat = write_catalog(make_catalog(rows), tmp_path / "catalog.parquet")
    state = tmp_path / "state.json"
    state.write_text(json.dumps({"selected": [{"sequence_id": "s1", "round": 0}]}))
    assert unselected_pool_ids(str(cat), None) == ["s0", "s1", "s2", "s3"]
    assert unselected_pool_ids(str(cat), str(state)) == ["s0", "s2", "s3"]
    from activelo_dist.errors import DataError

    state.write_text("{}")
    with pytest.raises(DataError, match="state.json"):
        unselected_pool_ids(str(cat), str(state))
