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
