"""API keys over both transports, HTTPS and gRPC TLS with mutual TLS, on real servers with their own certificates."""

from __future__ import annotations

import hmac
import socket
import ssl

import grpc
import httpx
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc
from pydantic import ValidationError

from service.grpc_stubs import pose_service_pb2_grpc as pb_grpc
from service.security import ApiKeys
from service.server import PoseServer, StartupError
from tests.service.certs import Authority
from tests.service.conftest import ServerThread, grpc_request, grpc_stub, post_poses, settings_for

KEY, SECOND_KEY = "k3y-0f-the-first-client-abcdef", "another.key_for+the/second=client"


@pytest.fixture(scope="module")
def keyed(tiny_checkpoint):
    """Two keys; health probes exempt, metrics and docs not."""
    running = ServerThread(
        settings_for(
            tiny_checkpoint,
            api_keys=f"{KEY},{SECOND_KEY}",
            auth_exempt="health",
            max_image_bytes=1_000_000,
            max_request_bytes=2_000_000,
        )
    ).start()
    yield running
    running.stop()


def pair(photos):
    return [("a.jpg", photos["chelsea.jpg"]), ("b.jpg", photos["coffee.jpg"])]


@pytest.mark.parametrize(
    ("headers", "fragment"),
    [
        ({}, "needs an API key"),
        ({"Authorization": "Bearer wrong-key-of-the-right-length"}, "not valid"),
        ({"Authorization": f"Basic {KEY}"}, "needs an API key"),
        ({"X-API-Key": KEY[:-1]}, "not valid"),
    ],
    ids=["none", "wrong bearer", "not bearer", "wrong x-api-key"],
)
def test_rest_without_a_valid_key_is_401(keyed, photos, headers, fragment):
    response = post_poses(keyed.url, pair(photos), headers=headers)
    assert response.status_code == 401
    assert response.headers["www-authenticate"].startswith("Bearer")
    error = response.json()["error"]
    assert error["code"] == "unauthenticated"
    assert fragment in error["message"]
    assert error["request_id"] == response.headers["x-request-id"]


@pytest.mark.parametrize("header", ["bearer", "x-api-key"])
def test_rest_with_a_key_is_served(keyed, photos, header):
    headers = {"Authorization": f"Bearer {KEY}"} if header == "bearer" else {"X-API-Key": SECOND_KEY}
    assert post_poses(keyed.url, pair(photos), headers=headers).status_code == 200


def test_exemptions_are_only_what_was_configured(keyed):
    assert httpx.get(keyed.url + "/healthz").status_code == 200
    assert httpx.get(keyed.url + "/readyz").status_code == 200
    for path in ("/metrics", "/openapi.json", "/docs", "/v1/model", "/v1/unknown", "/", "/static/page.js"):
        assert httpx.get(keyed.url + path).status_code == 401, path
    assert httpx.get(keyed.url + "/metrics", headers={"X-API-Key": KEY}).status_code == 200
    rejected = keyed.metrics()["aden_rejected"]
    assert rejected[("aden_rejected_total", (("reason", "unauthenticated"), ("transport", "rest")))] >= 5


def test_401_comes_before_the_body_is_read(keyed):
    """A request that declares 1.5 MB and sends none of it is refused at once, not after a timeout."""
    with socket.create_connection(("127.0.0.1", keyed.server.http_port), timeout=5) as sock:
        sock.sendall(
            b"POST /v1/poses HTTP/1.1\r\nHost: x\r\nContent-Type: multipart/form-data; boundary=b\r\n"
            b"Content-Length: 1500000\r\n\r\n"
        )
        assert sock.recv(65536).startswith(b"HTTP/1.1 401")


def test_grpc_keys(keyed, photos):
    request = grpc_request([d for _, d in pair(photos)])
    channel, stub = grpc_stub(keyed.grpc_target)
    with channel:
        for metadata, fragment in [
            ((), "needs an API key"),
            ((("authorization", "Bearer nope-nope-nope-nope"),), "not valid"),
            ((("x-api-key", SECOND_KEY + "x"),), "not valid"),
        ]:
            with pytest.raises(grpc.RpcError) as raised:
                stub.EstimatePoses(request, metadata=metadata, timeout=30)
            assert raised.value.code() == grpc.StatusCode.UNAUTHENTICATED
            assert fragment in raised.value.details()
        assert len(stub.EstimatePoses(request, metadata=(("authorization", f"Bearer {KEY}"),), timeout=30).images) == 2
        assert len(stub.EstimatePoses(request, metadata=(("x-api-key", SECOND_KEY),), timeout=30).images) == 2
        # Health is exempt (configured); reflection (docs) is not.
        health = health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(), timeout=10)
        assert health.status == health_pb2.HealthCheckResponse.SERVING
        reflect = reflection_pb2_grpc.ServerReflectionStub(channel)
        with pytest.raises(grpc.RpcError) as raised:
            list(reflect.ServerReflectionInfo(iter([reflection_pb2.ServerReflectionRequest(list_services="")])))
        assert raised.value.code() == grpc.StatusCode.UNAUTHENTICATED
    assert keyed.sample("aden_rejected", "aden_rejected_total", transport="grpc", reason="unauthenticated") >= 4


def test_keys_are_compared_in_constant_time_against_every_key(monkeypatch):
    calls = []
    real = hmac.compare_digest

    def counting(a, b):
        calls.append((len(a), len(b)))
        return real(a, b)

    monkeypatch.setattr(hmac, "compare_digest", counting)
    keys = ApiKeys([KEY, SECOND_KEY, "third-key-of-enough-length"])
    assert keys.valid(KEY)  # the first key matches, and the other two are still compared
    assert keys.valid("third-key-of-enough-length")
    assert not keys.valid("x")  # a short guess is hashed: compared at full length
    assert calls == [(32, 32)] * 9


def test_key_settings_say_how_to_fix_them(tmp_path, monkeypatch):
    with pytest.raises(ValidationError, match="at least 16 characters"):
        settings_for(tmp_path / "m", api_keys="short")
    with pytest.raises(ValidationError, match="no API keys"):
        settings_for(tmp_path / "m", auth_exempt="health")
    with pytest.raises(ValidationError, match="health"):
        settings_for(tmp_path / "m", api_keys=KEY, auth_exempt="everything")
    keys_file = tmp_path / "keys"
    keys_file.write_text(f"# mounted secret\n{KEY}\n\n{SECOND_KEY}\n")
    monkeypatch.setenv("ADEN_API_KEYS_FILE", str(keys_file))
    monkeypatch.setenv("ADEN_AUTH_EXEMPT", "health,metrics")
    settings = settings_for(tmp_path / "m")
    assert settings.keys() == (KEY, SECOND_KEY)
    assert KEY not in repr(settings)
    page = ApiKeys([KEY], ["page"])
    assert page.path_exempt("/")
    assert page.path_exempt("/static/page.js")
    assert not page.path_exempt("/v1/poses")


# TLS.
@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    directory = tmp_path_factory.mktemp("pki")
    ca, rogue = Authority(directory), Authority(directory, "rogue CA")
    return {
        "ca": ca,
        "server": ca.issue("server", server=True),
        "client": ca.issue("client", server=False),
        "rogue": rogue.issue("rogue-client", server=False),
    }


@pytest.fixture(scope="module")
def mutual(tiny_checkpoint, pki):
    server = pki["server"]
    running = ServerThread(
        settings_for(
            tiny_checkpoint, tls_cert_file=server.cert, tls_key_file=server.key, tls_client_ca_file=pki["ca"].pem
        )
    ).start()
    yield running
    running.stop()


def test_https_and_grpc_tls_with_client_certificates(mutual, pki, photos):
    url = f"https://127.0.0.1:{mutual.server.http_port}"
    client = pki["client"]
    trusted = ssl.create_default_context(cafile=str(pki["ca"].pem))
    trusted.load_cert_chain(client.cert, client.key)
    files = [("images", (n, d)) for n, d in pair(photos)]
    assert httpx.post(url + "/v1/poses", files=files, verify=trusted, timeout=30).status_code == 200
    # No client certificate, one from another CA, or plain HTTP: no answer.
    anonymous = ssl.create_default_context(cafile=str(pki["ca"].pem))
    rogue = ssl.create_default_context(cafile=str(pki["ca"].pem))
    rogue.load_cert_chain(pki["rogue"].cert, pki["rogue"].key)
    for context in (anonymous, rogue):
        with pytest.raises((httpx.ConnectError, httpx.ReadError, httpx.RemoteProtocolError)):
            httpx.get(url + "/readyz", verify=context, timeout=10)
    with pytest.raises(httpx.HTTPError):
        httpx.get(f"http://127.0.0.1:{mutual.server.http_port}/readyz", timeout=10)

    ca = pki["ca"].pem.read_bytes()
    request = grpc_request([d for _, d in pair(photos)])
    good = grpc.ssl_channel_credentials(ca, client.key.read_bytes(), client.cert.read_bytes())
    with grpc.secure_channel(mutual.grpc_target, good) as channel:
        assert len(pb_grpc.PoseServiceStub(channel).EstimatePoses(request, timeout=30).images) == 2
    for credentials in (
        grpc.ssl_channel_credentials(ca),
        grpc.ssl_channel_credentials(ca, pki["rogue"].key.read_bytes(), pki["rogue"].cert.read_bytes()),
    ):
        with grpc.secure_channel(mutual.grpc_target, credentials) as channel, pytest.raises(grpc.RpcError) as raised:
            pb_grpc.PoseServiceStub(channel).EstimatePoses(request, timeout=10)
        assert raised.value.code() == grpc.StatusCode.UNAVAILABLE
    with grpc.insecure_channel(mutual.grpc_target) as channel, pytest.raises(grpc.RpcError) as raised:
        pb_grpc.PoseServiceStub(channel).EstimatePoses(request, timeout=10)
    assert raised.value.code() == grpc.StatusCode.UNAVAILABLE


def test_server_only_tls(tiny_checkpoint, pki, photos):
    server = pki["server"]
    running = ServerThread(settings_for(tiny_checkpoint, tls_cert_file=server.cert, tls_key_file=server.key)).start()
    try:
        url = f"https://127.0.0.1:{running.server.http_port}"
        context = ssl.create_default_context(cafile=str(pki["ca"].pem))
        assert httpx.get(url + "/readyz", verify=context, timeout=10).status_code == 200
        with pytest.raises(httpx.ConnectError):  # an untrusted server certificate is refused by the client
            httpx.get(url + "/readyz", timeout=10)
        credentials = grpc.ssl_channel_credentials(pki["ca"].pem.read_bytes())
        with grpc.secure_channel(running.grpc_target, credentials) as channel:
            answer = pb_grpc.PoseServiceStub(channel).EstimatePoses(
                grpc_request([d for _, d in pair(photos)]), timeout=30
            )
        assert len(answer.images) == 2
    finally:
        running.stop()


def test_tls_settings_and_bad_certificates_fail_clearly(tiny_checkpoint, pki, tmp_path):
    server = pki["server"]
    with pytest.raises(ValidationError, match="both tls_cert_file and tls_key_file"):
        settings_for(tiny_checkpoint, tls_cert_file=server.cert)
    with pytest.raises(ValidationError, match="needs the server's own"):
        settings_for(tiny_checkpoint, tls_client_ca_file=pki["ca"].pem)
    with pytest.raises(ValidationError, match="not a readable file"):
        settings_for(tiny_checkpoint, tls_cert_file=tmp_path / "absent.crt", tls_key_file=server.key)
    garbage = tmp_path / "garbage.crt"
    garbage.write_text("-----BEGIN CERTIFICATE-----\nnot base64\n-----END CERTIFICATE-----\n")
    import asyncio

    async def start() -> None:
        pose_server = PoseServer(settings_for(tiny_checkpoint, tls_cert_file=garbage, tls_key_file=server.key))
        try:
            await pose_server.start()
        finally:
            await pose_server.abort()

    with pytest.raises(StartupError, match="TLS"):
        asyncio.run(start())
