"""`aden serve` as a process: refusing to start on a bad checkpoint or taken port, draining on SIGTERM."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time

import httpx
import pytest

from tests.service.conftest import post_poses, wait_for


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def serve(checkpoint, *flags: str) -> subprocess.Popen:
    env = {**os.environ, "ADEN_HOST": "127.0.0.1", "ADEN_THREADS": "1", "ADEN_PREPROCESS_WORKERS": "1"}
    return subprocess.Popen(
        [sys.executable, "-m", "model.cli", "serve", "--checkpoint", str(checkpoint), *flags],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )


@pytest.mark.parametrize("problem", ["missing", "corrupt", "truncated"])
def test_refuses_to_start_on_a_bad_checkpoint(tmp_path, tiny_checkpoint, problem):
    path = tmp_path / "model.safetensors"
    if problem == "corrupt":
        path.write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00not a safetensors header")
    elif problem == "truncated":  # a copy cut short, as by a full disk or an interrupted download
        data = tiny_checkpoint.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    http_port, grpc_port = free_port(), free_port()
    process = serve(path, "--http-port", str(http_port), "--grpc-port", str(grpc_port))
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 2
    expected = "not found" if problem == "missing" else "cannot be loaded"
    assert expected in stderr
    assert "--checkpoint" in stderr or "safetensors" in stderr
    assert '"message": "listening"' not in stderr  # never half-up: neither port was opened


def test_refuses_to_start_on_a_taken_port(tiny_checkpoint):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        process = serve(tiny_checkpoint, "--http-port", str(port), "--grpc-port", str(free_port()))
        _, stderr = process.communicate(timeout=120)
    assert process.returncode == 2
    assert f"cannot bind the REST port 127.0.0.1:{port}" in stderr


def test_sigterm_drains_in_flight_requests_and_exits_zero(tiny_checkpoint, photos):
    http_port, grpc_port = free_port(), free_port()
    process = serve(
        tiny_checkpoint,
        "--http-port", str(http_port),
        "--grpc-port", str(grpc_port),
        # In-flight requests wait in the queue when SIGTERM arrives, and the late request comes while the server
        # still answers 503: seconds, not tenths, so that a busy machine's delays do not reorder them.
        "--max-queue-delay-ms", "3000",
        "--batch-window", "fixed",
        "--shutdown-delay-s", "3",
        "--grace-period-s", "20",
    )  # fmt: skip
    url = f"http://127.0.0.1:{http_port}"
    try:
        assert wait_for(lambda: _ready(url), timeout=120), process.stderr.read() if process.poll() is not None else ""
        images = [("a.jpg", photos["chelsea.jpg"]), ("b.png", photos["left.png"])]
        results: list[int] = []
        threads = [
            threading.Thread(target=lambda: results.append(post_poses(url, images, timeout=60).status_code))
            for _ in range(3)
        ]
        for thread in threads:
            thread.start()
        assert wait_for(lambda: _in_flight(url) == 3, timeout=10, interval=0.01)
        process.send_signal(signal.SIGTERM)
        # Not ready at once, and new work is turned away, while the three in flight are still served.
        assert wait_for(lambda: httpx.get(url + "/readyz").status_code == 503, timeout=5, interval=0.02)
        late = post_poses(url, images)
        assert late.status_code == 503
        assert "shutting down" in late.json()["error"]["message"]
        for thread in threads:
            thread.join(timeout=60)
        assert results == [200, 200, 200]
        assert process.wait(timeout=60) == 0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    stderr = process.stderr.read()
    process.stderr.close()
    assert '"message": "draining"' in stderr
    assert '"message": "stopped"' in stderr
    with pytest.raises(httpx.ConnectError):
        httpx.get(url + "/healthz")


def _ready(url: str) -> bool:
    try:
        return httpx.get(url + "/readyz", timeout=1).status_code == 200
    except httpx.HTTPError:
        time.sleep(0.2)
        return False


def _in_flight(url: str) -> int:
    from prometheus_client.parser import text_string_to_metric_families

    text = httpx.get(url + "/metrics").text
    for family in text_string_to_metric_families(text):
        if family.name == "aden_queue_depth":
            return int(family.samples[0].value)
    return 0
