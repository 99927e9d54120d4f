"""`aden serve` in a child process on loopback, for tests that measure the server itself (RSS, signals, load).

`model_delay_s` makes every model call take that much longer (tests/service/slow_serve.py), so the
server's capacity is known however busy the machine is: the tests are about the server, not the model.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import psutil
from prometheus_client.parser import text_string_to_metric_families


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class ServedProcess:
    def __init__(self, checkpoint: Path, *flags: str, model_delay_s: float = 0.0, env: dict | None = None) -> None:
        self.http_port, self.grpc_port = free_port(), free_port()
        module = "tests.service.slow_serve" if model_delay_s else "model.cli"
        command = [sys.executable, "-m", module, "serve", "--checkpoint", str(checkpoint)]
        command += ["--http-port", str(self.http_port), "--grpc-port", str(self.grpc_port), *flags]
        self.env = {
            **os.environ,
            "ADEN_HOST": "127.0.0.1",
            "ADEN_THREADS": "1",
            "ADEN_PREPROCESS_WORKERS": "2",
            "ADEN_TEST_MODEL_DELAY_S": str(model_delay_s),
            **(env or {}),
        }
        self.command = command
        self.process: subprocess.Popen | None = None

    def start(self, timeout: float = 120) -> ServedProcess:
        # The server logs a line per request: to a file, so a full pipe can never block it.
        self._log = tempfile.NamedTemporaryFile("w+", prefix="aden-serve-", suffix=".log")  # noqa: SIM115
        self.process = subprocess.Popen(self.command, env=self.env, stdout=subprocess.DEVNULL, stderr=self._log)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.process.poll() is not None:
                raise RuntimeError(f"aden serve exited {self.process.returncode}: {self.stderr()}")
            try:
                if httpx.get(self.url + "/readyz", timeout=1).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        self.kill()
        raise RuntimeError("aden serve did not become ready")

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.http_port}"

    @property
    def grpc_target(self) -> str:
        return f"127.0.0.1:{self.grpc_port}"

    @property
    def pid(self) -> int:
        assert self.process is not None
        return self.process.pid

    def rss_bytes(self) -> int:
        return psutil.Process(self.pid).memory_info().rss

    def reset_peak_rss(self) -> None:
        """The kernel's high-water mark (VmHWM) restarts from the current RSS."""
        Path(f"/proc/{self.pid}/clear_refs").write_text("5")

    def peak_rss_bytes(self) -> int:
        for line in Path(f"/proc/{self.pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
        raise RuntimeError("no VmHWM")

    def open_fds(self) -> int:
        return psutil.Process(self.pid).num_fds()

    def threads(self) -> int:
        return psutil.Process(self.pid).num_threads()

    def metrics(self) -> dict[str, dict[tuple, float]]:
        families = {}
        for family in text_string_to_metric_families(httpx.get(self.url + "/metrics", timeout=10).text):
            families[family.name] = {(s.name, tuple(sorted(s.labels.items()))): s.value for s in family.samples}
        return families

    def sample(self, family: str, name: str, **labels: str) -> float:
        return self.metrics().get(family, {}).get((name, tuple(sorted(labels.items()))), 0.0)

    def terminate(self) -> None:
        assert self.process is not None
        self.process.send_signal(signal.SIGTERM)

    def wait(self, timeout: float) -> int:
        assert self.process is not None
        return self.process.wait(timeout=timeout)

    def stderr(self) -> str:
        return Path(self._log.name).read_text()

    def kill(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait()

    def stop(self) -> None:
        if self.process is None:
            return
        if self.process.poll() is None:
            self.terminate()
            try:
                self.process.wait(timeout=60)
            except subprocess.TimeoutExpired:
                self.kill()
        self._log.close()
