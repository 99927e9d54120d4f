"""Early answers reach clients that send their whole body before reading (urllib, requests), over HTTP and HTTPS.

The server answers 413 / 401 while the body still arrives, then reads and drops the rest (a lingering
close) instead of closing at once, which would make the kernel reset the connection under the client's
writes. The bodies are the issue's sizes (a 60 MB image, an 80 MB body): far past any socket buffer, so
the client is still writing when the answer comes.
"""

from __future__ import annotations

import json
import socket
import ssl
import threading
import time
import urllib.error
import urllib.request
import uuid

import httpx
import pytest
import requests

from tests.service.certs import Authority
from tests.service.conftest import ServerThread, settings_for

KEY = "lingering-close-test-key-0123456789"
MB = 1_000_000


def multipart(files: list[tuple[str, bytes]]) -> tuple[str, bytes]:
    boundary = uuid.uuid4().hex
    parts = [
        f'--{boundary}\r\nContent-Disposition: form-data; name="images"; filename="{name}"\r\n'
        f"Content-Type: image/jpeg\r\n\r\n".encode()
        + data
        + b"\r\n"
        for name, data in files
    ]
    return f"multipart/form-data; boundary={boundary}", b"".join(parts) + f"--{boundary}--\r\n".encode()


JPEG = b"\xff\xd8\xff"


def big_image() -> tuple[str, bytes]:
    """The issue's request: three images, the middle one 60 MB (over the 10 MiB image limit, under the 64 MiB body)."""
    return multipart([("a.jpg", JPEG + b"\0" * 1000), ("big.jpg", JPEG + b"\0" * (60 * MB)), ("c.jpg", JPEG)])


def big_body() -> tuple[str, bytes]:
    """A body over the 64 MiB request limit: refused from its Content-Length, before a byte of it is read."""
    return multipart([("a.jpg", JPEG + b"\0" * (80 * MB)), ("b.jpg", JPEG)])


CASES = {
    "image-over-limit": (big_image, {"X-API-Key": KEY}, 413, "image 1 ('big.jpg') is over the limit of 10485760"),
    "body-over-limit": (big_body, {"X-API-Key": KEY}, 413, "over the limit of 67108864"),
    "no-key": (big_image, {}, 401, "this server needs an API key"),
}


@pytest.fixture(scope="module")
def bodies() -> dict:
    """Built once, when a test here runs (not at collection: 140 MB)."""
    return {make: make() for make in (big_image, big_body)}


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    ca = Authority(tmp_path_factory.mktemp("pki"))
    return ca, ca.issue("server", server=True)


@pytest.fixture(scope="module", params=["http", "https"])
def served(request, tiny_checkpoint, pki):
    """(server, base URL, CA file or None): the production body limits (10 MiB an image, 64 MiB a body)."""
    ca, cert = pki
    tls = {"tls_cert_file": cert.cert, "tls_key_file": cert.key} if request.param == "https" else {}
    settings = settings_for(tiny_checkpoint, api_keys=(KEY,), auth_exempt=("health",), **tls)
    running = ServerThread(settings).start()
    yield running, f"{request.param}://127.0.0.1:{running.server.http_port}", (str(ca.pem) if tls else None)
    running.stop()


def post_urllib(url: str, body: tuple[str, bytes], headers: dict, cafile: str | None) -> tuple[int, dict]:
    """urllib: writes the whole body, then reads (and says `Connection: close`)."""
    content_type, data = body
    request = urllib.request.Request(url + "/v1/poses", data=data, headers={**headers, "Content-Type": content_type})
    context = ssl.create_default_context(cafile=cafile) if cafile else None
    try:
        with urllib.request.urlopen(request, timeout=60, context=context) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as error:
        with error:
            return error.code, json.loads(error.read())


def post_requests(url: str, body: tuple[str, bytes], headers: dict, cafile: str | None) -> tuple[int, dict]:
    """requests (urllib3): the same order, on a keep-alive connection."""
    content_type, data = body
    with requests.Session() as session:
        response = session.post(
            url + "/v1/poses",
            data=data,
            headers={**headers, "Content-Type": content_type},
            timeout=60,
            verify=cafile or True,
        )
        return response.status_code, response.json()


@pytest.mark.parametrize("client", [post_urllib, post_requests], ids=["urllib", "requests"])
@pytest.mark.parametrize("case", list(CASES))
def test_an_early_answer_reaches_a_client_that_reads_only_after_sending(served, bodies, client, case, figures):
    server, url, cafile = served
    make, headers, status, message = CASES[case]
    started = time.monotonic()
    answered, answer = client(url, bodies[make], headers, cafile)
    seconds = time.monotonic() - started
    assert answered == status, answer
    assert message in answer["error"]["message"]
    assert answer["error"]["request_id"]
    # The server serves on, and the dropped body cost it no request in flight.
    verify = ssl.create_default_context(cafile=cafile) if cafile else True
    assert httpx.get(url + "/readyz", verify=verify, timeout=10).status_code == 200
    assert server.engine.in_flight == 0
    scheme = url.partition(":")[0]
    figures.record(
        f"early_answer/{scheme}/{client.__name__.removeprefix('post_')}/{case}",
        status=answered,
        body_mb=round(len(bodies[make][1]) / MB, 1),
        seconds=round(seconds, 3),
    )


def test_without_lingering_the_same_client_gets_a_reset(tiny_checkpoint, bodies, figures):
    """The control: closing at once (http_linger_bytes=0) resets the connection under urllib's writes."""
    running = ServerThread(settings_for(tiny_checkpoint, http_linger_bytes=0)).start()
    try:
        with pytest.raises(urllib.error.URLError) as raised:
            post_urllib(running.url, bodies[big_image], {}, None)
        assert isinstance(raised.value.reason, ConnectionError)
        figures.record("early_answer_without_linger", client="urllib", error=type(raised.value.reason).__name__)
    finally:
        running.stop()


def test_lingering_stops_after_its_byte_bound(tiny_checkpoint, figures):
    """A body far past http_linger_bytes: the answer is readable, then the connection is cut, not drained."""
    running = ServerThread(settings_for(tiny_checkpoint, http_linger_bytes=4 * MB)).start()
    answer, sent, cut = bytearray(), 0, False
    try:
        with socket.create_connection(("127.0.0.1", running.server.http_port), timeout=10) as sock:

            def read() -> None:
                try:
                    while chunk := sock.recv(65536):
                        answer.extend(chunk)
                except OSError:
                    pass

            reader = threading.Thread(target=read, daemon=True)
            reader.start()
            declared = 500 * MB
            sock.sendall(
                b"POST /v1/poses HTTP/1.1\r\nHost: x\r\nContent-Type: multipart/form-data; boundary=b\r\n"
                + f"Content-Length: {declared}\r\n\r\n".encode()
            )
            block = b"\0" * 65536
            give_up = time.monotonic() + 20
            cut = False
            try:
                while sent < declared and time.monotonic() < give_up:
                    sock.sendall(block)
                    sent += len(block)
            except OSError:  # the server closed the connection
                cut = True
            reader.join(timeout=10)
    finally:
        running.stop()
    assert cut, f"the server read all {sent} bytes sent"
    assert bytes(answer).startswith(b"HTTP/1.1 413"), bytes(answer[:200])
    assert b"connection: close" in bytes(answer).lower()
    assert 4 * MB < sent < 100 * MB  # dropped past the bound only by what the socket buffers held
    figures.record("linger_byte_bound", linger_bytes=4 * MB, declared_bytes=500 * MB, sent_before_cut=sent)


def test_a_lingering_connection_does_not_hold_up_the_drain(tiny_checkpoint, monkeypatch):
    """A client that got its 413 and keeps the connection open: stopping the server closes it at once.

    The linger's idle bound and the grace period are a minute here (the linger's own bound is 30 s), so a drain
    that waited for the connection would take 30 s: far from what a stop takes on a busy machine, where the
    default 5 s idle bound was not.
    """
    from service.rest import connection

    monkeypatch.setattr(connection, "LINGER_IDLE_S", 60.0)
    running = ServerThread(settings_for(tiny_checkpoint, grace_period_s=60.0)).start()
    with socket.create_connection(("127.0.0.1", running.server.http_port), timeout=10) as sock:
        sock.sendall(
            b"POST /v1/poses HTTP/1.1\r\nHost: x\r\nContent-Type: multipart/form-data; boundary=b\r\n"
            + f"Content-Length: {500 * MB}\r\n\r\n".encode()
            + b"\0" * 100_000
        )
        assert sock.recv(65536).startswith(b"HTTP/1.1 413")
        started = time.monotonic()
        running.stop()  # the connection lingers (30 s, 60 s idle) unless the drain closes it
        stopped_s = time.monotonic() - started
        sock.settimeout(30)
        closed = False
        try:
            while sock.recv(65536):  # what is left of the answer, then the close
                pass
            closed = True
        except ConnectionResetError:
            closed = True
        except TimeoutError:
            pass
    assert closed
    assert stopped_s < 20
