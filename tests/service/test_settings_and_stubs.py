"""Settings from ADEN_* and flags; the committed gRPC stubs match the proto."""

from __future__ import annotations

import argparse

import pytest
from pydantic import ValidationError

from service import cli
from service.proto_gen import stale_stubs
from service.settings import ServiceSettings


def test_environment_then_flags(monkeypatch, tmp_path):
    monkeypatch.setenv("ADEN_HTTP_PORT", "8123")
    monkeypatch.setenv("ADEN_MAX_BATCH_IMAGES", "40")
    settings = ServiceSettings()
    assert settings.http_port == 8123
    assert settings.grpc_port == 50051
    assert settings.max_batch_images == 40
    parser = argparse.ArgumentParser()
    cli.configure(parser)
    args = parser.parse_args(["--http-port", "9000", "--checkpoint", str(tmp_path / "m.safetensors"), "--no-warmup"])
    overrides = {k: v for k, v in vars(args).items() if v is not None}
    flagged = ServiceSettings(**overrides)
    assert flagged.http_port == 9000
    assert flagged.max_batch_images == 40
    assert flagged.warmup is False
    assert flagged.compile is False  # opt-in: compiling costs about a minute at start
    compiled = ServiceSettings(**{k: v for k, v in vars(parser.parse_args(["--compile"])).items() if v is not None})
    assert compiled.compile is True


def test_bad_settings_say_how_to_fix_them(monkeypatch):
    with pytest.raises(ValidationError, match="raise ADEN_MAX_REQUEST_BYTES"):
        ServiceSettings(max_image_bytes=10_000_000, max_request_bytes=5_000_000)
    with pytest.raises(ValidationError, match="different ports"):
        ServiceSettings(http_port=9000, grpc_port=9000)
    with pytest.raises(ValidationError, match="max_batch_images"):
        ServiceSettings(max_batch_images=4)  # a request of 10 images must fit one batch
    monkeypatch.setenv("ADEN_MAX_QUEUE_REQUESTS", "zero")
    with pytest.raises(ValidationError, match="max_queue_requests"):
        ServiceSettings()


def test_committed_grpc_stubs_are_current():
    assert stale_stubs() == [], "run `make proto` and commit service/grpc_stubs/"


def test_connection_bounds_from_the_environment_and_flags(monkeypatch):
    defaults = ServiceSettings()
    assert (defaults.http_linger_s, defaults.http_linger_bytes) == (30.0, 128 * 1024 * 1024)
    assert (defaults.grpc_max_connections, defaults.grpc_max_streams_per_connection) == (512, 100)
    monkeypatch.setenv("ADEN_GRPC_MAX_CONNECTIONS", "64")
    monkeypatch.setenv("ADEN_HTTP_LINGER_S", "5")
    settings = cli.settings_from_flags(["--grpc-max-streams-per-connection", "8", "--http-linger-bytes", "1000000"])
    assert (settings.grpc_max_connections, settings.grpc_max_streams_per_connection) == (64, 8)
    assert (settings.http_linger_s, settings.http_linger_bytes) == (5.0, 1_000_000)
    with pytest.raises(ValidationError, match="grpc_max_connections"):
        ServiceSettings(grpc_max_connections=0)


def test_onnx_spin_from_the_environment_and_flags(monkeypatch):
    assert ServiceSettings().onnx_spin == "off"
    monkeypatch.setenv("ADEN_ONNX_SPIN", "within-runs")
    assert ServiceSettings().onnx_spin == "within-runs"
    parser = argparse.ArgumentParser()
    cli.configure(parser)
    flagged = {k: v for k, v in vars(parser.parse_args(["--onnx-spin", "off"])).items() if v is not None}
    assert ServiceSettings(**flagged).onnx_spin == "off"
    monkeypatch.setenv("ADEN_ONNX_SPIN", "always")
    with pytest.raises(ValidationError, match="onnx_spin"):
        ServiceSettings()


def test_capture_session_time_bounds_from_the_environment_and_flags(monkeypatch):
    def bounds(settings: ServiceSettings) -> tuple:
        return settings.stream_rate_min_frames, settings.stream_rate_window_s, settings.stream_max_session_s

    assert bounds(ServiceSettings()) == (4, 60, 600)
    monkeypatch.setenv("ADEN_STREAM_RATE_MIN_FRAMES", "10")
    monkeypatch.setenv("ADEN_STREAM_MAX_SESSION_S", "120")
    assert bounds(cli.settings_from_flags(["--stream-rate-window-s", "30"])) == (10, 30, 120)
    with pytest.raises(ValidationError, match="stream_rate_min_frames"):
        ServiceSettings(stream_rate_min_frames=0)
