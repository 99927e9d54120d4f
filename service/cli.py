"""`aden serve`: flags mirror ServiceSettings; each flag overrides its ADEN_* environment variable."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pydantic import ValidationError

_FLAGS: list[tuple[str, type, str]] = [
    ("host", str, "address to bind (ADEN_HOST; default 0.0.0.0)"),
    ("http_port", int, "REST port (ADEN_HTTP_PORT; default 8000; 0: any free port)"),
    ("grpc_port", int, "gRPC port (ADEN_GRPC_PORT; default 50051)"),
    ("checkpoint", Path, "safetensors checkpoint (ADEN_CHECKPOINT; default: the shipped model)"),
    ("box_finder", Path, "box finder weights (ADEN_BOX_FINDER; default: the shipped finder)"),
    ("device", str, "auto, cpu, cuda, cuda:N (ADEN_DEVICE; default auto)"),
    ("precision", str, "auto (with runtime auto: measured; else bf16 where native), fp32, bf16, int8 (ADEN_PRECISION)"),
    ("runtime", str, "auto (with precision auto: the fastest measured at start), torch, onnxruntime (ADEN_RUNTIME)"),
    ("onnx_cache", str, "onnxruntime's graph cache (ADEN_ONNX_CACHE; default: .onnx-cache beside the checkpoint)"),
    ("onnx_spin", str, "onnxruntime's threads spin-wait: off, or within-runs (ADEN_ONNX_SPIN; default off)"),
    ("threads", int, "torch intra-op threads (ADEN_THREADS; default: the CPU quota)"),
    ("model_lanes", int, "model calls at once, 1 or 2 (ADEN_MODEL_LANES; default 2 on a multi-core CPU)"),
    ("preprocess_workers", int, "decode/crop threads (ADEN_PREPROCESS_WORKERS)"),
    ("preprocess_nice", int, "nice value of the decode threads, 0-19 (ADEN_PREPROCESS_NICE; default 19)"),
    ("incoming_wait_ms", float, "with the CPU gate: a batch's wait for requests being decoded (default 100)"),
    ("loop", str, "event loop: asyncio or uvloop (ADEN_LOOP; default asyncio)"),
    ("max_batch_images", int, "images per model call (ADEN_MAX_BATCH_IMAGES; default 32)"),
    ("max_queue_delay_ms", float, "batching window after the first waiting request (default 5)"),
    ("batch_window", str, "incoming (wait only for requests being decoded) or fixed (ADEN_BATCH_WINDOW)"),
    ("max_queue_requests", int, "requests in progress before 429 (ADEN_MAX_QUEUE_REQUESTS; default 64)"),
    ("retry_after_s", int, "the Retry-After of a 429 (ADEN_RETRY_AFTER_S; default 1)"),
    ("request_timeout_s", float, "deadline of a request that sets none (default 30)"),
    ("max_image_bytes", int, "bytes of one image (default 10 MiB)"),
    ("max_request_bytes", int, "bytes of one request (default 64 MiB)"),
    ("max_image_pixels", int, "pixels of one decoded image (default 40 M)"),
    ("max_form_parts", int, "parts of one multipart form (default 32)"),
    ("upload_timeout_s", float, "time a request body / gRPC message may take to arrive, else 408 (default 60)"),
    ("stream_max_frames", int, "frames one capture session (gRPC StreamPoses) may hold (default 200)"),
    ("stream_max_sessions", int, "capture sessions open at once; one more: RESOURCE_EXHAUSTED (default 8)"),
    ("stream_idle_timeout_s", float, "a capture session's wait for its next frame, else it ends (default 30)"),
    ("stream_rate_window_s", float, "with --stream-rate-min-frames: a capture session's slowest rate (default 60)"),
    ("stream_rate_min_frames", int, "frames a capture session must send in each rate window, else it ends (default 4)"),
    ("stream_max_session_s", float, "the longest a capture session may last, from its start (default 600)"),
    ("stream_max_frame_bytes", int, "bytes of one frame of a capture session (default: max_image_bytes)"),
    ("http_keep_alive_s", float, "idle HTTP keep-alive connections are closed after (default 5)"),
    ("http_header_timeout_s", float, "time a client has to send a request's headers (default 10)"),
    ("http_linger_s", float, "after an early answer (413, 401...), seconds the body is still dropped (default 30)"),
    ("http_linger_bytes", int, "after an early answer, the most bytes of the body dropped (default 128 MiB)"),
    ("grpc_idle_timeout_s", float, "idle gRPC connections are closed after (default 300)"),
    ("grpc_max_connections", int, "open gRPC connections; beyond, closed at once (default 512)"),
    ("grpc_max_streams_per_connection", int, "calls in flight on one gRPC connection (default 100)"),
    # API keys themselves only from ADEN_API_KEYS or a file: a flag would show them in `ps`.
    ("api_keys_file", Path, "file of API keys, one a line (ADEN_API_KEYS_FILE; or ADEN_API_KEYS=k1,k2)"),
    ("auth_exempt", str, "groups open without a key: health,metrics,docs,page (ADEN_AUTH_EXEMPT)"),
    ("tls_cert_file", Path, "PEM certificate: HTTPS and gRPC TLS (ADEN_TLS_CERT_FILE)"),
    ("tls_key_file", Path, "PEM private key (ADEN_TLS_KEY_FILE)"),
    ("tls_client_ca_file", Path, "PEM CA: require client certificates, mutual TLS (ADEN_TLS_CLIENT_CA_FILE)"),
    ("grace_period_s", float, "time in-flight requests get on SIGTERM (default 30)"),
    ("shutdown_delay_s", float, "on SIGTERM, report not-ready this long before closing (default 0)"),
    ("log_level", str, "debug, info, warning, error"),
]


def configure(parser: argparse.ArgumentParser) -> None:
    for name, kind, help_text in _FLAGS:
        parser.add_argument("--" + name.replace("_", "-"), dest=name, type=kind, default=None, help=help_text)
    parser.add_argument(
        "--no-cpu-gate",
        dest="cpu_gate",
        action="store_const",
        const=False,
        default=None,
        help="decode beside the model call instead of between calls (ADEN_CPU_GATE=false; service/cpu_gate.py)",
    )
    parser.add_argument(
        "--no-find-boxes",
        dest="find_boxes",
        action="store_const",
        const=False,
        default=None,
        help="crop photos sent without a box at their centre instead of finding the object (ADEN_FIND_BOXES=false)",
    )
    parser.add_argument(
        "--no-warmup", dest="warmup", action="store_const", const=False, default=None, help="skip the warm-up batch"
    )
    parser.add_argument(
        "--no-channels-last",
        dest="channels_last",
        action="store_const",
        const=False,
        default=None,
        help="keep the backbone in NCHW layout (ADEN_CHANNELS_LAST=false)",
    )
    parser.add_argument(
        "--compile",
        dest="compile",
        action="store_const",
        const=True,
        default=None,
        help="torch.compile the model, compiled during the warm-up (ADEN_COMPILE=true)",
    )


def settings_from_args(args: argparse.Namespace):
    """ServiceSettings from parsed `aden serve` flags: the flags given override the ADEN_* environment."""
    from service.settings import ServiceSettings

    return ServiceSettings(
        **{k: v for k, v in vars(args).items() if k not in ("command", "command_line") and v is not None}
    )


def settings_from_flags(argv: list[str]):
    """The ServiceSettings `aden serve ARGV` would run with (its ADEN_* environment included)."""
    parser = argparse.ArgumentParser(prog="aden serve")
    configure(parser)
    return settings_from_args(parser.parse_args(argv))


def run(args: argparse.Namespace) -> int:
    from service.logs import configure_logging

    try:
        settings = settings_from_args(args)
    except ValidationError as error:
        problems = "; ".join(f"{'.'.join(str(p) for p in e['loc']) or 'settings'}: {e['msg']}" for e in error.errors())
        print(f"aden serve: invalid settings: {problems}", file=sys.stderr)
        return 2
    configure_logging(settings.log_level)
    from service.server import run as run_server

    return run_server(settings)
