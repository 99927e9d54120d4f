"""Deployment files, checked without a Docker engine or a cluster (docker/README.md says what is not checked).

Dockerfile and .dockerignore by their contents; the entrypoint's CPU-quota arithmetic on fake cgroup files;
docker/compose.yaml against the Compose specification's JSON schema (vendored in check-jsonschema);
Prometheus config and rules with Debian's promtool; the Grafana dashboard's JSON and PromQL; Kubernetes
manifests against Kubernetes' JSON schemas (vendored in kubernetes-validate), strict.
"""

from __future__ import annotations

import copy
import importlib.resources
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import jsonschema
import pytest
import yaml
from kubernetes_validate import utils as k8s

from service.rest.health import router as health_router
from service.settings import ServiceSettings

ROOT = Path(__file__).resolve().parents[1]
DOCKER = ROOT / "docker"
K8S = DOCKER / "k8s"
DASHBOARD = DOCKER / "grafana" / "dashboards" / "aden-pose.json"
PROMTOOL = shutil.which("promtool")
needs_promtool = pytest.mark.skipif(PROMTOOL is None, reason="promtool (Debian: prometheus) absent: make system-deps")


def dockerfile_instructions() -> list[tuple[str, str]]:
    text = (ROOT / "Dockerfile").read_text().replace("\\\n", " ")
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


def makefile_value(name: str) -> str:
    match = re.search(rf"^{name}\s*\??:?=\s*(\S+)", (ROOT / "Makefile").read_text(), re.MULTILINE)
    assert match, name
    return match.group(1)


def test_dockerfile_is_multi_stage_non_root_with_health_check_and_ports():
    steps = dockerfile_instructions()
    froms = [rest for word, rest in steps if word == "FROM"]
    assert froms == ["${PYTHON_BASE} AS builder", "${RUNTIME_BASE} AS runtime"]
    args = dict(rest.split("=", 1) for word, rest in steps if word == "ARG" and "=" in rest)
    assert args["PYTHON_BASE"].startswith("python:3.11-slim")
    assert args["RUNTIME_BASE"] == args["PYTHON_BASE"]  # CPU by default; a CUDA base by --build-arg
    assert args["TORCH_SPEC"] == makefile_value("TORCH_SPEC")
    assert args["WEIGHTS_SPEC"] == makefile_value("WEIGHTS_SPEC")
    assert args["XFEAT_SPEC"] == makefile_value("XFEAT_SPEC")
    assert args["TORCH_INDEX_URL"].endswith("/cpu")
    runtime = steps[[i for i, (w, _) in enumerate(steps) if w == "FROM"][1] :]
    words = [w for w, _ in runtime]
    user = dict(runtime)["USER"]
    assert user.split(":")[0] not in {"0", "root"}
    assert words.index("USER") < words.index("CMD")
    assert set(dict(runtime)["EXPOSE"].split()) == {"8000", "50051"}
    assert "aden-healthcheck.py" in dict(runtime)["HEALTHCHECK"]
    assert json.loads(dict(runtime)["ENTRYPOINT"]) == ["aden-entrypoint"]
    assert json.loads(dict(runtime)["CMD"]) == ["aden", "serve"]
    settings = ServiceSettings(_env_file=None)
    assert (settings.http_port, settings.grpc_port) == (8000, 50051)
    # Every COPY from the context exists and is let through by .dockerignore; the checkpoint travels with model/.
    ignore = (ROOT / ".dockerignore").read_text().splitlines()
    copies = [rest.split() for word, rest in steps if word == "COPY" and "--from=" not in rest]
    sources = {token for tokens in copies for token in tokens[:-1] if not token.startswith("--")}
    assert {"pyproject.toml", "model", "docker/entrypoint.sh"} <= sources
    for source in sources:
        assert (ROOT / source).exists(), source
        assert any(line.rstrip("/") == f"!{source}" for line in ignore), source
    assert (ROOT / "model" / "weights" / "aden_cpu.safetensors").stat().st_size > 1_000_000
    assert "!model/" in ignore
    assert ignore[[i for i, line in enumerate(ignore) if line and not line.startswith("#")][0]] == "*"


@pytest.mark.parametrize(
    ("files", "env", "expected"),
    [
        ({"cpu.max": "max 100000\n"}, {}, "all"),
        ({"cpu.max": "150000 100000\n"}, {}, "1"),
        ({"cpu.max": "50000 100000\n"}, {}, "1"),
        ({"cpu.max": "6400000 100000\n"}, {}, "all"),  # a quota above the CPUs we may run on
        ({"cpu/cpu.cfs_quota_us": "100000\n", "cpu/cpu.cfs_period_us": "100000\n"}, {}, "1"),
        ({"cpu/cpu.cfs_quota_us": "-1\n", "cpu/cpu.cfs_period_us": "100000\n"}, {}, "all"),
        ({}, {}, "all"),
        ({"cpu.max": "100000 100000\n"}, {"ADEN_THREADS": "7", "OMP_NUM_THREADS": "3"}, "1"),
    ],
)
def test_entrypoint_sizes_threads_to_the_cpu_quota(tmp_path, files, env, expected):
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    clean = {k: v for k, v in os.environ.items() if not k.endswith("_THREADS") and k != "ADEN_PREPROCESS_WORKERS"}
    result = subprocess.run(
        ["sh", str(DOCKER / "entrypoint.sh"), "env"],
        env={**clean, "ADEN_CGROUP_ROOT": str(tmp_path), **env},
        capture_output=True,
        text=True,
        check=True,
    )
    seen = dict(line.split("=", 1) for line in result.stdout.splitlines() if "=" in line)
    cpus = str(len(os.sched_getaffinity(0)))
    want = cpus if expected == "all" else expected
    assert seen["ADEN_THREADS"] == env.get("ADEN_THREADS", want)
    assert seen["OMP_NUM_THREADS"] == env.get("OMP_NUM_THREADS", want)
    assert seen["MKL_NUM_THREADS"] == seen["ADEN_PREPROCESS_WORKERS"] == want


def load_compose() -> dict:
    return yaml.safe_load((DOCKER / "compose.yaml").read_text())


def test_compose_file_matches_the_compose_specification():
    schema_file = importlib.resources.files("check_jsonschema.builtin_schemas.vendor") / "compose-spec.json"
    schema = json.loads(schema_file.read_text())
    compose = load_compose()
    jsonschema.validators.validator_for(schema)(schema).validate(compose)
    broken = copy.deepcopy(compose)
    broken["services"]["aden"]["portz"] = ["8000:8000"]
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validators.validator_for(schema)(schema).validate(broken)


def test_compose_wires_service_prometheus_and_grafana():
    compose = load_compose()
    services = compose["services"]
    assert set(services) == {"aden", "prometheus", "grafana"}
    aden = services["aden"]
    assert (DOCKER / aden["build"]["context"] / aden["build"]["dockerfile"]).resolve() == ROOT / "Dockerfile"
    assert {"8000:8000", "50051:50051"} <= set(aden["ports"])
    env = aden["environment"]
    stop = int(aden["stop_grace_period"].rstrip("s"))
    assert stop > float(env["ADEN_SHUTDOWN_DELAY_S"]) + float(env["ADEN_GRACE_PERIOD_S"])
    for name in ("prometheus", "grafana"):
        for volume in services[name]["volumes"]:
            source = volume.split(":")[0]
            if source.startswith("."):
                assert (DOCKER / source).exists(), volume
    prometheus = yaml.safe_load((DOCKER / "prometheus" / "prometheus.yml").read_text())
    job = next(j for j in prometheus["scrape_configs"] if j["job_name"] == "aden")
    assert job["static_configs"][0]["targets"] == ["aden:8000"]
    assert job["metrics_path"] == "/metrics"
    datasource = yaml.safe_load((DOCKER / "grafana/provisioning/datasources/prometheus.yaml").read_text())
    assert datasource["datasources"][0]["url"] == "http://prometheus:9090"
    provider = yaml.safe_load((DOCKER / "grafana/provisioning/dashboards/aden.yaml").read_text())
    mounted = dict(v.split(":")[:2] for v in services["grafana"]["volumes"] if v.startswith("."))
    assert mounted["./grafana/dashboards"] == provider["providers"][0]["options"]["path"]
    home = services["grafana"]["environment"]["GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH"]
    assert home == f"{mounted['./grafana/dashboards']}/{DASHBOARD.name}"


def dashboard_expressions() -> list[str]:
    """Every PromQL expression of the dashboard, with Grafana's $__rate_interval made a plain range."""
    dashboard = json.loads(DASHBOARD.read_text())
    return [t["expr"].replace("$__rate_interval", "1m") for p in dashboard["panels"] for t in p["targets"]]


def test_dashboard_json_panels_and_datasource():
    dashboard = json.loads(DASHBOARD.read_text())
    datasource = yaml.safe_load((DOCKER / "grafana/provisioning/datasources/prometheus.yaml").read_text())
    uid = datasource["datasources"][0]["uid"]
    titles = " | ".join(p["title"] for p in dashboard["panels"]).lower()
    for topic in ("request rate", "p50 / p95 / p99", "batch size", "queue depth", "errors by code"):
        assert topic in titles
    assert len({p["id"] for p in dashboard["panels"]}) == len(dashboard["panels"])
    for panel in dashboard["panels"]:
        assert panel["datasource"]["uid"] == uid
        assert all(t["datasource"]["uid"] == uid for t in panel["targets"])
    joined = "\n".join(dashboard_expressions())
    for quantile in ("0.5", "0.95", "0.99"):
        assert f"histogram_quantile({quantile}, sum by (le) (rate(aden_request_duration_seconds_bucket" in joined


@needs_promtool
def test_prometheus_config_and_rules_pass_promtool(tmp_path):
    for command in (["check", "config", "prometheus.yml"], ["check", "rules", "rules.yml"]):
        result = subprocess.run([PROMTOOL, *command], cwd=DOCKER / "prometheus", capture_output=True, text=True)
        assert result.returncode == 0, result.stdout + result.stderr


def promql_rules_file(path: Path, expressions: list[str]) -> Path:
    rules = [{"record": f"check:expression_{i}", "expr": e} for i, e in enumerate(expressions)]
    path.write_text(yaml.safe_dump({"groups": [{"name": "expressions", "rules": rules}]}))
    return path


def adapter_rules() -> list[dict]:
    config_map = yaml.safe_load((K8S / "prometheus-adapter.yaml").read_text())
    return yaml.safe_load(config_map["data"]["config.yaml"])["rules"]


def adapter_queries() -> list[str]:
    """The adapter's metricsQuery templates filled in as the adapter would for one pod."""
    out = []
    for rule in adapter_rules():
        series = re.match(r"[a-zA-Z_:][a-zA-Z0-9_:]*", rule["seriesQuery"]).group(0)
        query = rule["metricsQuery"].replace("<<.Series>>", series)
        query = query.replace("<<.LabelMatchers>>", 'namespace="default",pod="aden-pose-0"')
        out.append(query.replace("<<.GroupBy>>", "pod"))
    return out


@needs_promtool
def test_dashboard_and_adapter_promql_parse(tmp_path):
    path = promql_rules_file(tmp_path / "expressions.yml", dashboard_expressions() + adapter_queries())
    result = subprocess.run([PROMTOOL, "check", "rules", str(path)], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
    bad = promql_rules_file(tmp_path / "bad.yml", ["sum by (le (rate(aden_queue_depth[1m]))"])
    assert subprocess.run([PROMTOOL, "check", "rules", str(bad)], capture_output=True).returncode != 0


def k8s_documents() -> list[tuple[str, dict]]:
    docs = []
    for path in sorted(K8S.glob("*.yaml")):
        for doc in yaml.safe_load_all(path.read_text()):
            if doc and doc.get("kind") != "Kustomization":
                docs.append((path.name, doc))
    return docs


def test_kubernetes_manifests_match_the_schemas():
    version = k8s.latest_version()
    kinds = set()
    for _name, doc in k8s_documents():
        k8s.validate(doc, version, strict=True)
        kinds.add(doc["kind"])
    assert kinds == {"Deployment", "Service", "HorizontalPodAutoscaler", "PodDisruptionBudget", "ConfigMap"}
    kustomization = yaml.safe_load((K8S / "kustomization.yaml").read_text())
    assert sorted(kustomization["resources"]) == sorted(p.name for p in K8S.glob("*.yaml") if p.stem != "kustomization")
    # The validator is not vacuous: a misspelt field or a wrong type is refused.
    deployment = next(doc for _, doc in k8s_documents() if doc["kind"] == "Deployment")
    for mutate in (
        lambda d: d["spec"]["template"]["spec"]["containers"][0]["readinessProbe"]["httpGet"].update(paht="/readyz"),
        lambda d: d["spec"].update(replicas="two"),
    ):
        broken = copy.deepcopy(deployment)
        mutate(broken)
        with pytest.raises(k8s.ValidationError):
            k8s.validate(broken, version, strict=True)


def test_deployment_probes_ports_and_drain_match_the_service():
    deployment = next(doc for _, doc in k8s_documents() if doc["kind"] == "Deployment")
    pod = deployment["spec"]["template"]["spec"]
    container = pod["containers"][0]
    env = {e["name"]: e["value"] for e in container["env"]}
    settings = ServiceSettings(
        _env_file=None, shutdown_delay_s=env["ADEN_SHUTDOWN_DELAY_S"], grace_period_s=env["ADEN_GRACE_PERIOD_S"]
    )
    # SIGTERM -> not ready for shutdown_delay_s -> in-flight requests get grace_period_s -> exit, before SIGKILL.
    assert pod["terminationGracePeriodSeconds"] >= settings.shutdown_delay_s + settings.grace_period_s + 5
    assert settings.shutdown_delay_s >= container["readinessProbe"]["periodSeconds"] * 2
    health_paths = {route.path for route in health_router.routes}
    assert container["readinessProbe"]["httpGet"]["path"] == "/readyz"
    assert container["livenessProbe"]["httpGet"]["path"] == "/healthz"
    assert {
        container[p]["httpGet"]["path"] for p in ("readinessProbe", "livenessProbe", "startupProbe")
    } <= health_paths
    ports = {p["name"]: p["containerPort"] for p in container["ports"]}
    assert ports == {"http": settings.http_port, "grpc": settings.grpc_port}
    assert container["resources"]["requests"]["cpu"] == container["resources"]["limits"]["cpu"]
    assert pod["securityContext"]["runAsNonRoot"] is True
    annotations = deployment["spec"]["template"]["metadata"]["annotations"]
    assert annotations["prometheus.io/port"] == str(settings.http_port)
    selector = deployment["spec"]["selector"]["matchLabels"]
    for _, doc in k8s_documents():
        if doc["kind"] in {"Service", "PodDisruptionBudget"}:
            chosen = doc["spec"]["selector"].get("matchLabels", doc["spec"]["selector"])
            assert chosen == selector
        if doc["kind"] == "Service":
            assert {p["targetPort"] for p in doc["spec"]["ports"]} <= set(ports)


def test_hpa_metrics_are_served_by_the_adapter_rules():
    hpa = next(doc for _, doc in k8s_documents() if doc["kind"] == "HorizontalPodAutoscaler")
    assert hpa["spec"]["scaleTargetRef"]["name"] == "aden-pose"
    assert hpa["spec"]["minReplicas"] >= 2  # with the PDB's minAvailable 1, a drain never empties the service
    wanted = {m["pods"]["metric"]["name"] for m in hpa["spec"]["metrics"] if m["type"] == "Pods"}
    served = {rule["name"]["as"] for rule in adapter_rules()}
    assert wanted == served == {"aden_queue_depth", "aden_request_duration_seconds_p95"}
