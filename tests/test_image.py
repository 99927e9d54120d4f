"""The built image serves (issue 31): `make image` builds the Dockerfile with podman, then runs this test.

The container is started from the image as built, on loopback ports, and must report ready and answer one request
of two real photos with the shipped model. Skipped, with the reason, where podman, buildah or the image is missing
and nobody asked for the image; where ADEN_IMAGE names it (as `make image` does), the same reasons fail the test: a
check that skips after the build checks nothing.
"""

from __future__ import annotations

import io
import os
import shutil
import socket
import subprocess
import time
import uuid

import httpx
import numpy as np
import pytest
from PIL import Image
from skimage import data as skdata

IMAGE = os.environ.get("ADEN_IMAGE", "aden-pose:cpu")
ASKED_FOR = "ADEN_IMAGE" in os.environ  # `make image` sets it: then nothing may be missing
STORAGE = ["--storage-driver", "vfs"]
READY_WITHIN_S = 300  # the model loads and warms up on 2 busy cores; only a safety net, not an ordering

pytestmark = pytest.mark.slow


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def jpeg(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(array).convert("RGB").save(buffer, "JPEG", quality=90)
    return buffer.getvalue()


def missing(reason: str) -> None:
    """Fail where ADEN_IMAGE asked for the image, else skip."""
    if ASKED_FOR:
        pytest.fail(f"ADEN_IMAGE={IMAGE} was asked for, but {reason}")
    pytest.skip(reason)


@pytest.fixture(scope="module")
def container():
    """The image's entrypoint and command in a container of the image. Started by buildah with chroot isolation:
    podman's OCI runtime (crun) cannot start one on our machines ("setrlimit RLIMIT_NPROC: Operation not
    permitted", docker/README.md)."""
    for tool in ("podman", "buildah"):
        if shutil.which(tool) is None:
            missing(f"{tool} is not installed (make image installs it and builds the image)")
    if subprocess.run(["podman", *STORAGE, "image", "exists", IMAGE]).returncode != 0:
        missing(f"image {IMAGE} not built here: run `make image`")
    name = f"aden-test-{uuid.uuid4().hex[:8]}"
    made = subprocess.run(["buildah", *STORAGE, "from", "--name", name, IMAGE], capture_output=True, text=True)
    assert made.returncode == 0, made.stderr
    http, grpc_port = free_port(), free_port()
    server = subprocess.Popen(
        ["buildah", *STORAGE, "run", "--isolation", "chroot", "--network", "host",
         "-e", f"ADEN_HTTP_PORT={http}", "-e", f"ADEN_GRPC_PORT={grpc_port}", "-e", "ADEN_HOST=127.0.0.1",
         name, "--", "aden-entrypoint", "aden", "serve"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        yield f"http://127.0.0.1:{http}", server
    finally:
        server.terminate()
        try:
            server.wait(timeout=60)
        except subprocess.TimeoutExpired:
            server.kill()
        subprocess.run(["buildah", *STORAGE, "rm", name], capture_output=True)


def test_the_image_becomes_ready_and_answers_a_request(container):
    base, server = container
    deadline = time.monotonic() + READY_WITHIN_S
    ready = None
    while time.monotonic() < deadline:
        try:
            ready = httpx.get(f"{base}/readyz", timeout=5)
            if ready.status_code == 200:
                break
        except httpx.TransportError:
            pass
        assert server.poll() is None, "the container exited before it was ready"
        time.sleep(1)
    assert ready is not None, "no answer from /readyz in time"
    assert ready.status_code == 200, "not ready in time"
    photos = [
        ("images", ("astronaut.jpg", jpeg(skdata.astronaut()))),
        ("images", ("coffee.jpg", jpeg(skdata.coffee()))),
    ]
    answer = httpx.post(f"{base}/v1/poses", files=photos, data={"top_k": "3"}, timeout=120)
    assert answer.status_code == 200, answer.text
    body = answer.json()
    assert len(body["images"]) == 2
    assert len(body["images"][1]["hypotheses"]) == 3
    model = httpx.get(f"{base}/v1/model", timeout=10).json()
    assert model["preset"] == "cpu"  # the shipped checkpoint, not a test model
