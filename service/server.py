"""`aden serve`: one process, one asyncio loop, uvicorn (REST) and grpc.aio side by side, one model worker.

Start: load the checkpoint (refuse to start, non-zero exit, when it is missing or corrupt), bind both
ports (refuse when taken), warm the model up, then report ready. SIGTERM / SIGINT: not ready (503,
NOT_SERVING), optionally wait `shutdown_delay_s` so load balancers notice, stop accepting, let
in-flight requests finish within `grace_period_s`, exit 0.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import signal
import socket
import sys
import threading
import warnings
from collections.abc import Iterator
from pathlib import Path

import torch
import uvicorn
from PIL import Image

from model.checkpoint import read_metadata
from model.choice_cache import VerdictCache, cache_key
from model.config import ModelConfig
from model.file_digest import file_sha256
from model.geometry import CAMERA_CONVENTION, QUATERNION_ORDER
from model.inference import PosePredictor
from model.measured_choice import Candidate, Verdict, choose_served, chooses_by_measurement, serving_candidates
from model.onnx_int8 import int8_accepted
from model.onnx_runtime import default_cache_dir
from model.photo_crop import BoxFinding
from service.engine import ModelInfo, PoseEngine
from service.grpc_service import Health, build_grpc_server
from service.metrics import Metrics
from service.model_thread import model_thread
from service.rest.app import create_app
from service.rest.connection import http_protocol
from service.security import grpc_server_credentials, uvicorn_ssl_options
from service.sessions import SessionSlots
from service.settings import ServiceSettings

log = logging.getLogger("aden.server")


class StartupError(Exception):
    """The server cannot start; the message says why and what to change."""


def load_model(settings: ServiceSettings) -> tuple[PosePredictor, ModelInfo]:
    """The predictor and what it reports about itself; StartupError for a missing or corrupt checkpoint.

    With runtime and precision both auto (the defaults) the runtime and precision are chosen by measurement here,
    before the server is ready, or read from the verdict cached beside the graph cache (model/measured_choice.py)."""
    path = Path(settings.checkpoint)
    device = settings.resolved_device()
    cache_dir = Path(settings.onnx_cache) if settings.onnx_cache else default_cache_dir(path)

    def build(runtime: str, precision: str) -> PosePredictor:
        return PosePredictor.from_checkpoint(
            path,
            device,
            precision,
            settings.channels_last,
            compile=settings.compile,
            runtime=runtime,  # type: ignore[arg-type]
            onnx_cache=cache_dir,
            onnx_spin=settings.onnx_spin,
        )

    try:
        metadata = read_metadata(path)
        if chooses_by_measurement(settings.runtime, settings.precision, settings.compile):
            backbone = ModelConfig.from_dict(json.loads(metadata["config"])).backbone
            # int8 only where its offline accuracy record passed (model/onnx_int8.py); then it is part of the
            # verdict's key, so a record written later is measured, not hidden by a verdict made without it.
            int8 = int8_accepted(cache_dir, file_sha256(path))
            candidates = serving_candidates(device, backbone, int8)
            key = cache_key(path, device, settings.resolved_threads())
            if int8:
                key["int8"] = "accepted"
            cache = VerdictCache(cache_dir, key)
            predictor, verdict = choose_served(lambda c: build(c.runtime, c.precision), candidates, cache)
        else:
            predictor = build(settings.runtime, settings.precision)
            verdict = Verdict(Candidate(predictor.runtime, predictor.precision), "flags")
    except FileNotFoundError as error:
        raise StartupError(
            f"{error}: pass --checkpoint PATH (or ADEN_CHECKPOINT) naming a checkpoint written by save_checkpoint"
        ) from error
    except Exception as error:  # corrupt header, wrong format, weights that do not fit the stored config
        raise StartupError(f"checkpoint {path} cannot be loaded: {error}") from error
    choice = verdict.to_dict()
    log.info("runtime choice: %s", verdict.summary(), extra={"fields": {"runtime_choice": choice}})
    config = predictor.config
    info = ModelInfo(
        name=metadata.get("name", "aden"),
        version=metadata.get("version") or f"sha256:{file_sha256(path)[:12]}",
        preset=config.name,
        num_hypotheses=config.num_hypotheses,
        image_size=config.image_size,
        device=str(predictor.device),
        precision=predictor.precision,
        runtime=predictor.runtime,
        runtime_choice=choice,
        temperature=predictor.temperature,
        photos_temperature=predictor.photos_temperature,
        ranking=predictor.ranking,
        candidates=predictor.candidates,
        camera_convention=CAMERA_CONVENTION,
        quaternion_order=QUATERNION_ORDER,
    )
    return predictor, info


def load_finder(settings: ServiceSettings) -> BoxFinding:
    """The box finder (model/box_finder); StartupError for missing or corrupt weights."""
    from model.box_finder.runtime import BoxFinder

    path = Path(settings.box_finder)
    try:
        return BoxFinder(path)
    except FileNotFoundError as error:
        raise StartupError(
            f"{error}: pass --box-finder PATH (ADEN_BOX_FINDER), or --no-find-boxes to crop photos sent without a "
            "box at their centre"
        ) from error
    except Exception as error:
        raise StartupError(f"box finder {path} cannot be loaded: {error}") from error


def _bind(host: str, port: int) -> socket.socket:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    # proto IPPROTO_TCP, not 0: asyncio sets TCP_NODELAY only on accepted sockets whose proto says TCP, and
    # without it Nagle holds a response's body behind its headers until the client's delayed ACK (+40 ms on
    # every request of a keep-alive connection, measured).
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as error:
        sock.close()
        message = f"cannot bind the REST port {host}:{port} ({error.strerror}): choose another --http-port"
        raise StartupError(message) from error
    sock.listen(2048)
    sock.setblocking(False)
    return sock


class _Uvicorn(uvicorn.Server):
    """uvicorn without its own signal handling: the pose server drains both transports itself."""

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield


class PoseServer:
    """Both transports and the engine, in the running loop. `start()`, then `wait()`; `stop()` drains."""

    def __init__(self, settings: ServiceSettings) -> None:
        self.settings = settings
        self.http_port = 0
        self.grpc_port = 0
        self._stop_requested = asyncio.Event()
        self._stopped = asyncio.Event()

    async def start(self) -> None:
        s = self.settings
        torch.set_num_threads(s.resolved_threads())
        executor = model_thread()  # loads the model, then runs it: its one team of OpenMP threads
        try:
            predictor, info = await asyncio.get_running_loop().run_in_executor(executor, load_model, s)
        except BaseException:
            executor.shutdown(wait=False)
            raise
        self.metrics = Metrics(s.max_batch_images)
        self.metrics.set_runtime_choice(info.runtime_choice)
        finder = await asyncio.get_running_loop().run_in_executor(executor, load_finder, s) if s.find_boxes else None
        self.engine = PoseEngine(predictor, s, self.metrics, info, model_executor=executor, finder=finder)
        self.health = Health()
        await self.health.set_serving(False)
        self.sessions = SessionSlots(s.stream_max_sessions, self.metrics, s.retry_after_s)
        self.grpc = build_grpc_server(self.engine, s, self.health, self.sessions)
        taken = f"cannot bind the gRPC port {s.host}:{s.grpc_port} (in use?): choose another --grpc-port"
        try:
            credentials = grpc_server_credentials(s)
        except OSError as error:
            raise StartupError(f"cannot read the TLS files: {error}") from error
        try:
            if credentials is None:
                self.grpc_port = self.grpc.add_insecure_port(f"{s.host}:{s.grpc_port}")
            else:
                self.grpc_port = self.grpc.add_secure_port(f"{s.host}:{s.grpc_port}", credentials)
        except RuntimeError as error:
            raise StartupError(f"{taken}, or the TLS certificate and key are not valid PEM") from error
        if not self.grpc_port:
            raise StartupError(taken)
        sock = _bind(s.host, s.http_port)
        self.http_port = sock.getsockname()[1]
        config = uvicorn.Config(
            create_app(self.engine),
            log_config=None,
            access_log=False,
            lifespan="off",
            timeout_graceful_shutdown=max(1, int(s.grace_period_s + 0.999)),
            timeout_keep_alive=max(1, round(s.http_keep_alive_s)),
            http=http_protocol(s.http_header_timeout_s, s.http_linger_s, s.http_linger_bytes),
            log_level=s.log_level,
            **uvicorn_ssl_options(s),
        )
        try:
            config.load()  # builds the TLS context now, so a bad certificate stops the start with a clear error
        except (OSError, ValueError) as error:  # ssl.SSLError is an OSError
            raise StartupError(f"cannot load the TLS certificate and key for HTTPS: {error}") from error
        self.uvicorn = _Uvicorn(config)
        logging.getLogger("uvicorn.access").disabled = True  # one line per request is ours, with its timing
        await self.grpc.start()
        self._http_task = asyncio.create_task(self.uvicorn.serve(sockets=[sock]), name="aden-uvicorn")
        while not self.uvicorn.started:
            if self._http_task.done():
                self._http_task.result()
                raise StartupError("the REST server stopped during startup")
            await asyncio.sleep(0.01)
        log.info(
            "listening",
            extra={"fields": {"http_port": self.http_port, "grpc_port": self.grpc_port, "model": info.__dict__}},
        )
        await self.engine.start()  # warm-up; ready afterwards
        await self.health.set_serving(True)
        log.info("ready", extra={"fields": {"http_port": self.http_port, "grpc_port": self.grpc_port}})

    async def abort(self) -> None:
        """Closes whatever a failed start opened, so no half-up server is left listening."""
        if hasattr(self, "uvicorn"):
            self.uvicorn.should_exit = True
            with contextlib.suppress(Exception):
                await self._http_task
        if hasattr(self, "grpc"):
            with contextlib.suppress(Exception):
                await self.grpc.stop(0)
        if hasattr(self, "engine"):
            with contextlib.suppress(Exception):
                await self.engine.close()

    def request_stop(self) -> None:
        self._stop_requested.set()

    async def wait(self) -> None:
        """Returns once a stop was requested and the drain finished."""
        await self._stop_requested.wait()
        await self.stop()

    async def stop(self) -> None:
        if self._stopped.is_set():
            return
        self._stopped.set()
        s = self.settings
        log.info("draining", extra={"fields": {"in_flight": self.engine.in_flight, "grace_s": s.grace_period_s}})
        self.engine.begin_drain()
        self.sessions.close()  # open capture sessions end (UNAVAILABLE) once their current frame is answered
        await self.health.set_serving(False)
        if s.shutdown_delay_s:
            await asyncio.sleep(s.shutdown_delay_s)
        self.uvicorn.should_exit = True  # closes the listener; open requests finish
        grpc_stopped = asyncio.create_task(self.grpc.stop(s.grace_period_s))
        finished = await self.engine.wait_idle(s.grace_period_s)
        if not finished:
            log.warning("grace period over", extra={"fields": {"abandoned": self.engine.in_flight}})
            self.uvicorn.force_exit = True
        await grpc_stopped
        with contextlib.suppress(Exception):
            await self._http_task
        await self.engine.close()
        log.info("stopped")


async def serve(settings: ServiceSettings) -> int:
    server = PoseServer(settings)
    try:
        await server.start()
    except BaseException:
        await server.abort()
        raise
    loop = asyncio.get_running_loop()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, server.request_stop)
    await server.wait()
    return 0


def _loop_factory(name: str):  # noqa: ANN202 - asyncio.Runner's loop_factory
    """asyncio's own event loop (the default), or uvloop's (ADEN_LOOP=uvloop; docs/performance.md measures both)."""
    if name == "asyncio":
        return None
    try:
        import uvloop
    except ImportError as error:
        raise StartupError("ADEN_LOOP=uvloop needs uvloop: pip install uvloop, or use the asyncio loop") from error
    return uvloop.new_event_loop


def run(settings: ServiceSettings) -> int:
    # Our own pixel limit (settings.max_image_pixels) refuses large images; Pillow's warning is noise.
    warnings.filterwarnings("ignore", category=Image.DecompressionBombWarning)
    try:
        with asyncio.Runner(loop_factory=_loop_factory(settings.loop)) as runner:
            return runner.run(serve(settings))
    except StartupError as error:
        log.error("cannot start", extra={"fields": {"reason": str(error)}})
        print(f"aden serve: error: {error}", flush=True, file=sys.stderr)
        return 2
    except Exception as error:  # e.g. the warm-up batch failed: not a server to keep up
        log.exception("server failed")
        print(f"aden serve: error: {type(error).__name__}: {error}", flush=True, file=sys.stderr)
        return 1
