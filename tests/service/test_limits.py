"""Limits enforced while reading, over raw sockets: body size (declared and chunked), slow uploads, idle connections."""

from __future__ import annotations

import contextlib
import socket
import threading
import time

import grpc
import httpx
import pytest

from tests.service.conftest import ServerThread, grpc_request, grpc_stub, post_poses, settings_for, wait_for

BODY_LIMIT = 2_000_000


@pytest.fixture(scope="module")
def strict(tiny_checkpoint):
    running = ServerThread(
        settings_for(
            tiny_checkpoint,
            max_image_bytes=1_000_000,
            max_request_bytes=BODY_LIMIT,
            upload_timeout_s=1.0,
            http_header_timeout_s=1.0,
            http_keep_alive_s=1.0,
            http_linger_s=1.0,
            max_form_parts=6,
        )
    ).start()
    yield running
    running.stop()


def connect(server: ServerThread) -> socket.socket:
    sock = socket.create_connection(("127.0.0.1", server.server.http_port), timeout=10)
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return sock


def read_all(sock: socket.socket, into: bytearray) -> None:
    try:
        while chunk := sock.recv(65536):
            into.extend(chunk)
    except OSError:
        pass


def read_response(sock: socket.socket) -> bytes:
    """One HTTP/1.1 response: headers, then Content-Length bytes of body."""
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(65536)
        if not chunk:
            return data
        data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    length = next(
        int(line.split(b":")[1]) for line in head.split(b"\r\n") if line.lower().startswith(b"content-length")
    )
    while len(body) < length:
        chunk = sock.recv(65536)
        if not chunk:
            break
        body += chunk
    return head + b"\r\n\r\n" + body


HEAD = b"POST /v1/poses HTTP/1.1\r\nHost: x\r\nContent-Type: multipart/form-data; boundary=b\r\n"
PART = b"--b\r\nContent-Disposition: form-data; name=images; filename=a.jpg\r\n\r\n"


def test_declared_content_length_over_the_limit_is_413_before_any_body(strict):
    with connect(strict) as sock:
        sock.sendall(HEAD + f"Content-Length: {BODY_LIMIT + 1}\r\n\r\n".encode())
        answer = read_response(sock)
    assert answer.startswith(b"HTTP/1.1 413"), answer[:200]
    assert b"over the limit of 2000000" in answer


def test_chunked_body_without_length_is_413_while_it_is_still_arriving(strict):
    """An endless chunked upload: the 413 arrives while the client still sends, and the connection is closed.

    After the early answer the server reads and drops what still comes (so the client gets to read the
    answer: a lingering close), until http_linger_s (1 s here) closes the connection.
    """
    answer = bytearray()
    sent, answered_at, closed_at = 0, None, None
    with connect(strict) as sock:
        reader = threading.Thread(target=read_all, args=(sock, answer), daemon=True)
        reader.start()
        sock.sendall(HEAD + b"Transfer-Encoding: chunked\r\n\r\n")
        block = PART + b"\xff" * 60_000
        give_up = time.monotonic() + 8
        try:
            while time.monotonic() < give_up:
                sock.sendall(f"{len(block):x}\r\n".encode() + block + b"\r\n")
                sent += len(block)
                block = b"\xff" * 60_000
                if answer and answered_at is None:
                    answered_at = time.monotonic()
                time.sleep(0.002)
        except OSError:  # the server closed the connection
            closed_at = time.monotonic()
        reader.join(timeout=10)
    assert bytes(answer).startswith(b"HTTP/1.1 413"), bytes(answer[:300])
    # Image 0 passed the 1 MB image limit first (the body limit is 2 MB); either way the upload was cut short.
    assert b"over the limit of 1000000 bytes" in answer
    assert closed_at is not None, f"the server read all {sent} bytes"
    assert answered_at is None or closed_at - answered_at < 4


def test_chunked_body_over_the_body_limit_names_the_body(strict):
    small = b"\x89PNG" + b"\x00" * 900_000  # under the image limit; three of them exceed the body limit
    answer = bytearray()
    with connect(strict) as sock:
        reader = threading.Thread(target=read_all, args=(sock, answer), daemon=True)
        reader.start()
        sock.sendall(HEAD + b"Transfer-Encoding: chunked\r\n\r\n")
        with contextlib.suppress(OSError):  # the server may close before the last chunk
            for index in range(3):
                block = (b"\r\n" if index else b"") + PART.replace(b"a.jpg", f"{index}.png".encode()) + small
                sock.sendall(f"{len(block):x}\r\n".encode() + block + b"\r\n")
        reader.join(timeout=10)
    assert bytes(answer).startswith(b"HTTP/1.1 413"), bytes(answer[:300])
    assert b"request body is over the limit of 2000000" in answer


def test_slow_upload_is_408_after_the_upload_timeout(strict):
    with connect(strict) as sock:
        started = time.monotonic()  # before the request is sent: the server's clock cannot have started earlier
        sock.sendall(HEAD + b"Content-Length: 500000\r\n\r\n" + PART + b"\xff" * 1000)
        answer = read_response(sock)  # the client stalls
        waited = time.monotonic() - started
    assert answer.startswith(b"HTTP/1.1 408"), answer[:300]
    assert b"did not arrive within 1 s" in answer
    assert 0.8 < waited < 5
    assert wait_for(
        lambda: strict.sample("aden_rejected", "aden_rejected_total", transport="rest", reason="upload_timeout") >= 1
    )


@pytest.mark.parametrize("sends", [b"", b"POST /v1/poses HTTP/1.1\r\nHost: x\r\nContent-"], ids=["idle", "slowloris"])
def test_connections_that_never_finish_their_headers_are_closed(strict, sends):
    started = time.monotonic()  # before the connection: the server's header clock cannot have started earlier
    with connect(strict) as sock:
        sock.sendall(sends)
        assert sock.recv(65536) == b""  # closed by the server
        waited = time.monotonic() - started
    assert 0.8 < waited < 5


def test_idle_keep_alive_connection_is_closed(strict):
    with connect(strict) as sock:
        sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        assert read_response(sock).startswith(b"HTTP/1.1 200")
        started = time.monotonic()
        assert sock.recv(65536) == b""
        assert time.monotonic() - started < 5
    # A client that keeps its connection busy is not cut off by the header clock.
    with httpx.Client(base_url=strict.url) as client:
        for _ in range(4):
            assert client.get("/healthz").status_code == 200
            time.sleep(0.4)


def test_client_gone_mid_upload_is_counted_as_499_not_500(strict):
    before = strict.sample("aden_requests", "aden_requests_total", transport="rest", code="500")
    gone_before = strict.sample("aden_requests", "aden_requests_total", transport="rest", code="499")
    with connect(strict) as sock:
        sock.sendall(HEAD + b"Content-Length: 500000\r\n\r\n" + PART + b"\xff" * 1000)
        time.sleep(0.1)  # not an ordering: read before or after the hang-up, the body is cut short either way
    assert wait_for(
        lambda: strict.sample("aden_requests", "aden_requests_total", transport="rest", code="499") >= gone_before + 1
    )
    assert strict.sample("aden_requests", "aden_requests_total", transport="rest", code="500") == before
    assert strict.engine.in_flight == 0


def test_too_many_form_parts(strict, photos):
    response = post_poses(strict.url, [("a.jpg", photos["chelsea.jpg"][:100])] * 7)
    assert response.status_code == 400
    assert "more than 6 parts" in response.json()["error"]["message"]


def test_grpc_receive_limit_is_the_request_limit(strict):
    channel, stub = grpc_stub(strict.grpc_target)
    with channel, pytest.raises(grpc.RpcError) as raised:
        stub.EstimatePoses(grpc_request([b"\xff\xd8\xff" + b"\x00" * 700_000] * 3), timeout=30)
    assert raised.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
    assert str(BODY_LIMIT) in raised.value.details()
    channel, stub = grpc_stub(strict.grpc_target)
    with channel, pytest.raises(grpc.RpcError) as raised:  # under the message limit, over the image limit
        stub.EstimatePoses(grpc_request([b"\xff\xd8\xff" + b"\x00" * 1_100_000, b"\xff\xd8\xff"]), timeout=30)
    assert raised.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "over the limit of 1000000" in raised.value.details()
