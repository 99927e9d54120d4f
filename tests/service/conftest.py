"""Real servers on loopback (in a background thread, port 0), a tiny checkpoint, real photos."""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import os
import platform
import shlex
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import grpc
import httpx
import numpy as np
import pytest
from PIL import Image
from prometheus_client.parser import text_string_to_metric_families
from skimage import data as skdata

from model.aden import ADen
from model.checkpoint import RankingChoice, save_checkpoint, write_calibrated, write_ranking
from model.config import tiny
from service.grpc_stubs import pose_service_pb2 as pb
from service.grpc_stubs import pose_service_pb2_grpc as pb_grpc
from service.server import PoseServer
from service.settings import ServiceSettings

FIGURES_ENV = "ADEN_RELIABILITY_JSON"
MM_CANDIDATES = 6  # mm_server's: fewer than a test's top_k, so its lists end in unscored hypotheses


def _hardware() -> dict:
    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import psutil
    import torch

    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "memory_gib": round(psutil.virtual_memory().total / 2**30, 1),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": torch.__version__,
    }


class Figures:
    """Measured figures, by test, for docs/reliability.md: written to $ADEN_RELIABILITY_JSON when it is set."""

    def __init__(self) -> None:
        self.records: dict[str, dict] = {}
        self.load_at_start = [round(x, 2) for x in os.getloadavg()]

    def record(self, name: str, **values) -> None:
        self.records[name] = {**values, "recorded_at": time.strftime("%Y-%m-%dT%H:%M:%S%z")}

    def write(self, path: Path) -> None:
        existing = json.loads(path.read_text()) if path.exists() else {}
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
        runs = existing.get("runs", {})
        earlier_load = {k: v for k, v in existing.get("hardware", {}).items() if k.startswith("load_average")}
        for run in runs.values():  # figures of an earlier run keep the load they were measured under
            for key, value in earlier_load.items():
                run.setdefault(key, value)
        command = shlex.join(["pytest", *sys.argv[1:]])
        load = {
            "load_average_at_start": self.load_at_start,
            "load_average_at_end": [round(x, 2) for x in os.getloadavg()],
        }
        runs.update(
            {name: {**values, "commit": commit, "command": command, **load} for name, values in self.records.items()}
        )
        hardware = {**_hardware(), **load}
        document = {"hardware": hardware, "runs": runs}
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(document, indent=2, sort_keys=True) + "\n")


@pytest.fixture(scope="session")
def figures() -> Iterator[Figures]:
    recorded = Figures()
    yield recorded
    target = os.environ.get(FIGURES_ENV)
    if target and recorded.records:
        recorded.write(Path(target))


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory) -> Path:
    import torch

    torch.manual_seed(0)
    return save_checkpoint(tmp_path_factory.mktemp("weights") / "tiny.safetensors", ADen(tiny().model))


def encode(array: np.ndarray, fmt: str, **options) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format=fmt, **options)
    return buffer.getvalue()


@pytest.fixture(scope="session")
def photos() -> dict[str, bytes]:
    """Real photos in the three accepted formats."""
    left, right, _ = skdata.stereo_motorcycle()
    return {
        "chelsea.jpg": encode(skdata.chelsea(), "JPEG", quality=90),
        "coffee.jpg": encode(skdata.coffee(), "JPEG", quality=90),
        "astronaut.jpg": encode(skdata.astronaut(), "JPEG", quality=90),
        "left.png": encode(left, "PNG"),
        "right.webp": encode(right, "WEBP", quality=80),
    }


class ServerThread:
    """A PoseServer in its own event loop on a background thread, as `aden serve` runs it."""

    def __init__(self, settings: ServiceSettings) -> None:
        self.settings = settings
        self.loop = asyncio.new_event_loop()
        self.server = PoseServer(settings)
        self._thread = threading.Thread(target=self.loop.run_forever, daemon=True)

    def start(self) -> ServerThread:
        self._thread.start()
        asyncio.run_coroutine_threadsafe(self.server.start(), self.loop).result(timeout=60)
        return self

    def stop(self) -> None:
        asyncio.run_coroutine_threadsafe(self.server.stop(), self.loop).result(timeout=60)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(timeout=10)
        self.loop.close()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server.http_port}"

    @property
    def grpc_target(self) -> str:
        return f"127.0.0.1:{self.server.grpc_port}"

    @property
    def engine(self):
        return self.server.engine

    @property
    def server_loop(self) -> asyncio.AbstractEventLoop:
        return self.loop

    def metrics(self) -> dict[str, dict[tuple, float]]:
        """family name -> {(sample name, sorted labels): value}, parsed by prometheus_client's parser."""
        keys = self.settings.keys()
        headers = {"X-API-Key": keys[0]} if keys else {}
        text = httpx.get(self.url + "/metrics", headers=headers, timeout=10).text
        families = {}
        for family in text_string_to_metric_families(text):
            families[family.name] = {(s.name, tuple(sorted(s.labels.items()))): s.value for s in family.samples}
        return families

    def sample(self, family: str, name: str, **labels: str) -> float:
        return self.metrics().get(family, {}).get((name, tuple(sorted(labels.items()))), 0.0)


def settings_for(checkpoint: Path, **overrides) -> ServiceSettings:
    base = {
        "host": "127.0.0.1",
        "http_port": 0,
        "grpc_port": 0,
        "checkpoint": checkpoint,
        "device": "cpu",
        "threads": 1,
        "preprocess_workers": 2,
        "grace_period_s": 5.0,
    }
    return ServiceSettings(**{**base, **overrides})


@pytest.fixture(scope="module")
def server(tiny_checkpoint) -> Iterator[ServerThread]:
    """The default server: a short batching window, the production limits but smaller byte limits."""
    running = ServerThread(
        settings_for(
            tiny_checkpoint,
            max_queue_delay_ms=40,
            max_image_bytes=1_000_000,
            max_request_bytes=3_000_000,
            max_image_pixels=4_000_000,
        )
    ).start()
    yield running
    running.stop()


@pytest.fixture(scope="module")
def mm_server(tiny_checkpoint, tmp_path_factory) -> Iterator[ServerThread]:
    """A server whose checkpoint is ranked as the shipped one is (MM at the discriminator's top candidates, with a
    temperature), so its lists are in another order than the discriminator's."""
    folder = tmp_path_factory.mktemp("mm-weights")
    ranked = write_ranking(tiny_checkpoint, folder / "tiny-mm.safetensors", RankingChoice("mm", MM_CANDIDATES))
    calibrated = write_calibrated(ranked, ranked, 2.0, {"test": "ranked like the shipped model"})
    running = ServerThread(settings_for(calibrated, max_queue_delay_ms=0)).start()
    yield running
    running.stop()


def post_poses(
    url: str, images: list[tuple[str, bytes]], timeout: float = 30, headers=None, **fields
) -> httpx.Response:
    files = [("images", (name, data, "application/octet-stream")) for name, data in images]
    data = {k: str(v) for k, v in fields.items()}
    if not files:  # still multipart/form-data, with the fields as its only parts
        files, data = [(k, (None, v)) for k, v in data.items()], {}
    return httpx.post(url + "/v1/poses", files=files, data=data, headers=headers, timeout=timeout)


def grpc_request(images: list[bytes], boxes=None, top_k: int = 0) -> pb.EstimatePosesRequest:
    boxes = boxes or [None] * len(images)
    items = [
        pb.InputImage(data=d) if b is None else pb.InputImage(data=d, box=pb.Box(x0=b[0], y0=b[1], x1=b[2], y1=b[3]))
        for d, b in zip(images, boxes, strict=True)
    ]
    return pb.EstimatePosesRequest(images=items, top_k=top_k)


def grpc_stub(target: str) -> tuple[grpc.Channel, pb_grpc.PoseServiceStub]:
    channel = grpc.insecure_channel(target, options=[("grpc.max_send_message_length", 64 * 1024 * 1024)])
    return channel, pb_grpc.PoseServiceStub(channel)


def rest_poses(answer: dict) -> list[np.ndarray]:
    """Per image: (K, 17) = rotation (9, row-major), quaternion (4), translation (3), probability."""
    out = []
    for image in answer["images"]:
        rows = [
            [*np.ravel(h["rotation"]), *h["quaternion_xyzw"], *h["translation"], h["probability"]]
            for h in image["hypotheses"]
        ]
        out.append(np.array(rows, dtype=np.float64))
    return out


def grpc_poses(answer: pb.EstimatePosesResponse) -> list[np.ndarray]:
    out = []
    for image in answer.images:
        rows = [[*h.rotation, *h.quaternion_xyzw, *h.translation, h.probability] for h in image.hypotheses]
        out.append(np.array(rows, dtype=np.float64))
    return out


def wait_for(predicate, timeout: float = 30.0, interval: float = 0.05) -> bool:
    """Polls `predicate` until it holds: the deadline is a safety net for a busy machine, never an ordering."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(interval)
    return predicate()


async def until(predicate, timeout: float = 30.0, interval: float = 0.01) -> bool:
    """wait_for inside a coroutine (the test's own event loop keeps running its client calls)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        await asyncio.sleep(interval)
    return predicate()


HELD_WINDOW_S = 3600.0


class BatchHold:
    """Holds a ServerThread's batching window open: while held, no batch leaves the queue, however slow the machine.

    A test then decides when a waiting request may be computed, instead of racing the window: what it does to
    a request in the queue (its client gives up, its deadline passes, a second request joins it) happens before
    the model could be called. `waiting` counts the requests in the queue now (submitted, not yet answered,
    cancelled or expired), so a test can wait for a request to be there before it acts. `release()` puts the
    window back and wakes the batcher, which then computes what still waits. Only for the fixed window
    (`batch_window="fixed"`, under `max_batch_images` waiting): the incoming one dispatches as soon as nothing is
    on its way, whatever the window. Test-only: it sets the batcher's `max_queue_delay_s` (read afresh on every
    pass of its loop), wraps its `submit` to count, and sets its `_arrived` event to wake it.
    """

    def __init__(self, server: ServerThread) -> None:
        self.server = server
        self.batcher = server.engine.batcher
        if self.batcher.wait_for_incoming:
            raise ValueError("BatchHold holds a fixed batching window only (batch_window='fixed')")
        self._window = self.batcher.max_queue_delay_s
        self.held = False
        self.waiting = 0

    def _wake(self) -> None:
        self.server.loop.call_soon_threadsafe(self.batcher._arrived.set)

    def hold(self) -> BatchHold:
        """Enter with nothing waiting (the batcher is woken, so requests dropped earlier are pruned first)."""
        real = type(self.batcher).submit.__get__(self.batcher)

        async def submit(item, images, deadline=None):
            self.waiting += 1  # in the server's loop, before the request is queued (no await in between)
            try:
                return await real(item, images, deadline)
            finally:
                self.waiting -= 1

        self.batcher.max_queue_delay_s = HELD_WINDOW_S
        self.batcher.submit = submit
        self.held = True
        self._wake()
        assert wait_for(lambda: self.batcher.depth == 0 and not self.batcher.busy), "requests still wait"
        return self

    def release(self) -> None:
        if self.held:
            self.held = False
            self.batcher.max_queue_delay_s = self._window
            del self.batcher.submit  # the class's own again
            self._wake()


@contextlib.contextmanager
def batches_held(server: ServerThread) -> Iterator[BatchHold]:
    hold = BatchHold(server)
    try:
        yield hold.hold()
    finally:
        hold.release()
