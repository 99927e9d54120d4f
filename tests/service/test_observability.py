"""The exposition against the real scraper: Debian's Prometheus on loopback scrapes a running server.

Also: every metric the dashboard, the recording rules and the HPA's adapter rules name exists in the
server's real /metrics, every dashboard expression evaluates in that Prometheus, and the image's
HEALTHCHECK script answers by readiness.
"""

from __future__ import annotations

import math
import re
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
import yaml

from service.client import GrpcClient, RestClient
from tests.service.conftest import wait_for
from tests.test_deploy import DOCKER, adapter_queries, dashboard_expressions

PROMETHEUS = shutil.which("prometheus")
METRIC = re.compile(r"\baden_[a-z_]+\b")


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _exposed_samples(server) -> set[str]:
    text = httpx.get(server.url + "/metrics", timeout=10).text
    return {line.split("{")[0].split(" ")[0] for line in text.splitlines() if line and not line.startswith("#")}


def _send_some(server, photos, rest_count: int = 5, grpc_count: int = 3) -> int:
    images = [photos["chelsea.jpg"], photos["coffee.jpg"], photos["left.png"]]
    with RestClient(server.url) as rest, GrpcClient(server.grpc_target) as grpc_client:
        for _ in range(rest_count):
            rest.estimate(images, top_k=2)
        for _ in range(grpc_count):
            grpc_client.estimate(images[:2], top_k=2)
    return rest_count + grpc_count


def test_every_metric_named_by_dashboard_rules_and_adapter_is_exposed(server, photos):
    _send_some(server, photos, 1, 1)
    exposed = _exposed_samples(server)
    rules = (DOCKER / "prometheus" / "rules.yml").read_text()
    named = set()
    for text in [*dashboard_expressions(), *adapter_queries(), rules]:
        named |= set(METRIC.findall(text))
    assert named, "no metric names found"
    missing = sorted(named - exposed)
    assert not missing, f"named but not exposed by the service: {missing}"


def test_healthcheck_script_follows_readiness(server):
    script = DOCKER / "healthcheck.py"
    env = {"ADEN_HTTP_PORT": str(server.server.http_port), "PATH": "/usr/bin:/bin"}
    assert subprocess.run([sys.executable, str(script)], env=env, timeout=30).returncode == 0
    env["ADEN_HTTP_PORT"] = str(_free_port())
    result = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=30)
    assert result.returncode == 1
    assert "not ready" in result.stderr


class Prometheus:
    def __init__(self, folder: Path, target: str) -> None:
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        config = {
            "global": {"scrape_interval": "1s", "evaluation_interval": "1s"},
            "rule_files": [str(DOCKER / "prometheus" / "rules.yml")],
            "scrape_configs": [
                {"job_name": "aden", "metrics_path": "/metrics", "static_configs": [{"targets": [target]}]}
            ],
        }
        (folder / "prometheus.yml").write_text(yaml.safe_dump(config))
        self.log = (folder / "prometheus.log").open("w")
        self.process = subprocess.Popen(
            [
                PROMETHEUS,
                f"--config.file={folder / 'prometheus.yml'}",
                f"--storage.tsdb.path={folder / 'data'}",
                f"--web.listen-address=127.0.0.1:{self.port}",
                "--log.level=warn",
            ],
            stdout=self.log,
            stderr=subprocess.STDOUT,
        )

    def ready(self) -> bool:
        try:
            return httpx.get(self.url + "/-/ready", timeout=2).status_code == 200
        except httpx.HTTPError:
            return False

    def query(self, expr: str) -> list[dict]:
        answer = httpx.get(self.url + "/api/v1/query", params={"query": expr}, timeout=10).json()
        assert answer["status"] == "success", (expr, answer)
        return answer["data"]["result"]

    def scalar(self, expr: str) -> float | None:
        result = self.query(expr)
        return float(result[0]["value"][1]) if result else None

    def stop(self) -> None:
        self.process.terminate()
        try:
            self.process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout=10)
        self.log.close()


@pytest.fixture
def prometheus(server, tmp_path):
    if PROMETHEUS is None:
        pytest.skip("Debian's prometheus is not installed: `make system-deps` installs it")
    running = Prometheus(
        tmp_path, server.grpc_target.replace(str(server.server.grpc_port), str(server.server.http_port))
    )
    try:
        assert wait_for(running.ready, timeout=30), (tmp_path / "prometheus.log").read_text()
        yield running
    finally:
        running.stop()


def _quantile_from_buckets(buckets: list[tuple[float, float]], q: float) -> float:
    """Prometheus' histogram_quantile on cumulative (upper bound, count) pairs, sorted, +Inf last."""
    total = buckets[-1][1]
    rank = q * total
    lower, below = 0.0, 0.0
    for upper, count in buckets:
        if count >= rank:
            if math.isinf(upper):
                return lower
            return lower + (upper - lower) * (rank - below) / (count - below)
        lower, below = upper, count
    raise AssertionError("unreachable")


def test_real_prometheus_scrapes_the_service_and_answers_histogram_quantile(server, photos, prometheus):
    assert wait_for(lambda: prometheus.scalar('up{job="aden"}') == 1.0, timeout=20), prometheus.query("up")
    before = prometheus.scalar("sum(aden_requests_total)") or 0.0
    sent = _send_some(server, photos)
    # Scraped after the last request: Prometheus counts exactly what the server counted.
    counted = server.metrics()["aden_requests"]
    expected = sum(value for (name, _), value in counted.items() if name == "aden_requests_total")
    assert expected >= before + sent
    assert wait_for(lambda: prometheus.scalar("sum(aden_requests_total)") == expected, timeout=20)

    # p99 over every request so far, from the scraped buckets, equals the same formula on our own exposition.
    families = server.metrics()["aden_request_duration_seconds"]
    buckets: dict[float, float] = {}
    for (name, labels), value in families.items():
        if name.endswith("_bucket"):
            upper = float(dict(labels)["le"])
            buckets[upper] = buckets.get(upper, 0.0) + value
    p99_ours = _quantile_from_buckets(sorted(buckets.items()), 0.99)
    p99 = prometheus.scalar("histogram_quantile(0.99, sum by (le) (aden_request_duration_seconds_bucket))")
    assert p99 == pytest.approx(p99_ours, rel=1e-9)
    assert 0 < p99 < 60

    # Over a window: the rate-based quantile the dashboard plots is a finite number of seconds.
    windowed = prometheus.scalar(
        "histogram_quantile(0.99, sum by (le) (rate(aden_request_duration_seconds_bucket[1m])))"
    )
    assert windowed is not None
    assert 0 < windowed <= max(b for b in buckets if not math.isinf(b))
    by_transport = prometheus.query(
        "histogram_quantile(0.99, sum by (le, transport) (rate(aden_request_duration_seconds_bucket[1m])))"
    )
    assert {r["metric"]["transport"] for r in by_transport} == {"rest", "grpc"}

    # The batcher's histograms and gauge, as Grafana shows them.
    mean_batch = prometheus.scalar("sum(aden_batch_images_sum) / sum(aden_batch_images_count)")
    assert mean_batch is not None
    assert 2 <= mean_batch <= server.settings.max_batch_images
    assert prometheus.scalar("sum(aden_queue_depth)") == 0.0

    # Every dashboard expression evaluates; the rate panels have data; the recording rules produce series.
    for expr in dashboard_expressions():
        prometheus.query(expr)
    assert prometheus.query("sum by (transport, code) (rate(aden_requests_total[1m]))")
    assert wait_for(lambda: bool(prometheus.query("aden:request_duration_seconds:p99")), timeout=20)
    assert wait_for(lambda: bool(prometheus.query("aden:batch_images:mean1m")), timeout=10)
