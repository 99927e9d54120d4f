"""Servers a load test starts on loopback for its run: `aden serve`, or a peer serving the same model.

Each runs in its own process group, so that stopping it also stops the processes it started (LitServe's worker
and manager processes outlive their parent otherwise, and would load the machine of the next measurement).
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import httpx

PEERS = ("litserve",)


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class LocalServer:
    """`aden serve` in a child process on loopback (its log to a temporary file), stopped with SIGTERM."""

    name = "aden serve"
    ready_path = "/readyz"

    def __init__(self, extra: Sequence[str]) -> None:
        self.http_port, self.grpc_port = free_port(), free_port()
        self.command = [sys.executable, "-m", "model.cli", "serve", "--host", "127.0.0.1"]
        self.command += ["--http-port", str(self.http_port), "--grpc-port", str(self.grpc_port), *extra]
        self._start()

    def _start(self) -> None:
        self.log = tempfile.NamedTemporaryFile("w+", prefix="aden-loadtest-serve-", suffix=".log")  # noqa: SIM115
        # Its own process group: a server's children (LitServe's worker and manager processes) are stopped with it.
        self.process = subprocess.Popen(
            self.command, stdout=subprocess.DEVNULL, stderr=self.log, start_new_session=True
        )

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.http_port}"

    def wait_ready(self, timeout_s: float = 180) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.process.poll() is not None:
                raise SystemExit(
                    f"error: {self.name} exited {self.process.returncode}: {Path(self.log.name).read_text()}"
                )
            try:
                if httpx.get(self.url + self.ready_path, timeout=1).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        self.stop()
        raise SystemExit(f"error: {self.name} did not become ready")

    def stop(self) -> None:
        """SIGTERM to the server's process group (a drain for `aden serve`), SIGKILL to what is left after 60 s."""
        group = self.process.pid
        with contextlib.suppress(ProcessLookupError):
            os.killpg(group, signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.process.wait(timeout=60)
        end = time.monotonic() + 10
        while group_alive(group) and time.monotonic() < end:  # children that outlive their parent's exit
            time.sleep(0.1)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(group, signal.SIGKILL)
        self.process.wait()
        self.log.close()


def group_alive(group: int) -> bool:
    try:
        os.killpg(group, 0)
    except ProcessLookupError:
        return False
    return True


class PeerServer(LocalServer):
    """The same model served by a peer (perf/litserve_peer.py) on loopback; REST only."""

    ready_path = "/health"

    def __init__(self, peer: str) -> None:
        self.name, self.http_port, self.grpc_port = peer, free_port(), 0
        self.command = [sys.executable, "-m", f"perf.{peer}_peer", "--port", str(self.http_port)]
        self._start()
