"""Who may call, and over what: API keys for both transports, TLS / mutual TLS, and the gRPC guard.

API keys are optional (`ADEN_API_KEYS`, `ADEN_API_KEYS_FILE`); once one is set every endpoint needs
one, except the groups named in `ADEN_AUTH_EXEMPT` (health, metrics, docs). A key is compared with
every configured key in constant time (`hmac.compare_digest` over SHA-256 digests, all keys each
time), so neither the answer's timing nor its content tells how close a guess was.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import ssl
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

import grpc

from service.errors import ErrorKind, ServiceError
from service.grpc_interceptors import HandlerInterceptor
from service.settings import ExemptGroup, ServiceSettings

log = logging.getLogger("aden.security")

# REST paths and gRPC services of each exempt group.
EXEMPT_PATHS: dict[ExemptGroup, tuple[str, ...]] = {
    "health": ("/healthz", "/readyz"),
    "metrics": ("/metrics",),
    "docs": ("/docs", "/docs/oauth2-redirect", "/redoc", "/openapi.json"),
    # The page itself is static; it asks its user for a key and sends it with /v1/poses.
    "page": ("/", "/static/"),
}
EXEMPT_GRPC_SERVICES: dict[ExemptGroup, tuple[str, ...]] = {
    "health": ("grpc.health.v1.Health",),
    "metrics": (),
    "docs": ("grpc.reflection.v1alpha.ServerReflection", "grpc.reflection.v1.ServerReflection"),
    "page": (),
}
MISSING_KEY = (
    "this server needs an API key: send `Authorization: Bearer <key>` or `X-API-Key: <key>` "
    "(gRPC: metadata authorization or x-api-key)"
)
WRONG_KEY = "the API key is not valid: check it against the server's ADEN_API_KEYS"


def _digest(key: str) -> bytes:
    return hashlib.sha256(key.encode("utf-8", "surrogateescape")).digest()


class ApiKeys:
    """The configured keys and exemptions; `check(headers)` raises UNAUTHENTICATED or returns."""

    def __init__(self, keys: Iterable[str], exempt: Iterable[ExemptGroup] = ()) -> None:
        self._digests = [_digest(key) for key in keys]
        groups = set(exempt)
        self.exempt_paths = frozenset(p for g in groups for p in EXEMPT_PATHS[g])
        self.exempt_services = frozenset(s for g in groups for s in EXEMPT_GRPC_SERVICES[g])

    @classmethod
    def from_settings(cls, settings: ServiceSettings) -> ApiKeys:
        return cls(settings.keys(), settings.auth_exempt)

    @property
    def enabled(self) -> bool:
        return bool(self._digests)

    def valid(self, candidate: str) -> bool:
        """Constant time in the candidate: every key is compared, with no early exit."""
        offered = _digest(candidate)
        matched = False
        for digest in self._digests:
            matched |= hmac.compare_digest(offered, digest)
        return matched

    def check(self, headers: Mapping[str, str]) -> None:
        """`headers`: lower-case names. Bearer token or X-API-Key; ServiceError(UNAUTHENTICATED) when wrong."""
        if not self.enabled:
            return
        candidate = headers.get("x-api-key")
        authorization = headers.get("authorization")
        if candidate is None and authorization is not None:
            scheme, _, token = authorization.strip().partition(" ")
            if scheme.lower() == "bearer" and token.strip():
                candidate = token.strip()
        if candidate is None:
            raise ServiceError(ErrorKind.UNAUTHENTICATED, MISSING_KEY)
        if not self.valid(candidate):
            raise ServiceError(ErrorKind.UNAUTHENTICATED, WRONG_KEY)

    def path_exempt(self, path: str) -> bool:
        """Exact paths, and prefixes that end in "/" (other than "/" itself)."""
        if path in self.exempt_paths:
            return True
        return any(p != "/" and p.endswith("/") and path.startswith(p) for p in self.exempt_paths)

    def method_exempt(self, method: str) -> bool:
        """`method`: "/package.Service/Method"."""
        return method.lstrip("/").partition("/")[0] in self.exempt_services


# TLS.
def uvicorn_ssl_options(settings: ServiceSettings) -> dict[str, Any]:
    """uvicorn.Config keyword arguments for HTTPS (and client certificates under mutual TLS)."""
    if not settings.tls:
        return {}
    options: dict[str, Any] = {"ssl_certfile": str(settings.tls_cert_file), "ssl_keyfile": str(settings.tls_key_file)}
    if settings.tls_client_ca_file is not None:
        options.update(ssl_ca_certs=str(settings.tls_client_ca_file), ssl_cert_reqs=ssl.CERT_REQUIRED)
    return options


def grpc_server_credentials(settings: ServiceSettings) -> grpc.ServerCredentials | None:
    """TLS credentials for the gRPC port (require_client_auth under mutual TLS); None for plaintext."""
    if not settings.tls:
        return None
    cert, key = Path(str(settings.tls_cert_file)), Path(str(settings.tls_key_file))
    pair = (key.read_bytes(), cert.read_bytes())
    ca = None if settings.tls_client_ca_file is None else Path(settings.tls_client_ca_file).read_bytes()
    return grpc.ssl_server_credentials([pair], root_certificates=ca, require_client_auth=ca is not None)


# The gRPC guard: keys, and requests that are not protobuf at all.
class MalformedRequest:
    """What the guarded deserializer returns for bytes that do not parse; answered INVALID_ARGUMENT."""

    def __init__(self, error: Exception) -> None:
        self.error = error


def _aborting(handler: grpc.RpcMethodHandler, code: grpc.StatusCode, message: str) -> grpc.RpcMethodHandler:
    """A handler of the same shape as `handler` that answers `code` without running it."""

    async def unary(request: Any, context: grpc.aio.ServicerContext) -> Any:
        await context.abort(code, message)

    async def streaming(request: Any, context: grpc.aio.ServicerContext) -> Any:
        await context.abort(code, message)
        yield  # pragma: no cover (makes this an async generator)

    kinds = {
        (False, False): grpc.unary_unary_rpc_method_handler,
        (False, True): grpc.unary_stream_rpc_method_handler,
        (True, False): grpc.stream_unary_rpc_method_handler,
        (True, True): grpc.stream_stream_rpc_method_handler,
    }
    build = kinds[(handler.request_streaming, handler.response_streaming)]
    behaviour = streaming if handler.response_streaming else unary
    return build(
        behaviour,
        request_deserializer=handler.request_deserializer,
        response_serializer=handler.response_serializer,
    )


def _tolerant(handler: grpc.RpcMethodHandler, message_type: str) -> grpc.RpcMethodHandler:
    """A unary-unary handler whose undecodable requests get INVALID_ARGUMENT instead of gRPC's INTERNAL. A
    stream-stream handler gets each undecodable message as a MalformedRequest from context.read(), and answers it
    itself (service/grpc_service.py: next_frame)."""
    deserialize = handler.request_deserializer
    if deserialize is None:
        return handler

    def safe_deserialize(data: bytes) -> Any:
        try:
            return deserialize(data)
        except Exception as error:  # protobuf's DecodeError, and anything a broken message raises
            return MalformedRequest(error)

    if handler.stream_stream is not None:
        return grpc.stream_stream_rpc_method_handler(
            handler.stream_stream,
            request_deserializer=safe_deserialize,
            response_serializer=handler.response_serializer,
        )
    behaviour = handler.unary_unary
    if behaviour is None:
        return handler

    async def guarded(request: Any, context: grpc.aio.ServicerContext) -> Any:
        if isinstance(request, MalformedRequest):
            await context.abort(
                grpc.StatusCode.INVALID_ARGUMENT,
                f"the request is not a valid {message_type} protobuf message ({request.error}): "
                "build it with the stubs of proto/pose/v1/pose_service.proto",
            )
        return await behaviour(request, context)

    return grpc.unary_unary_rpc_method_handler(
        guarded, request_deserializer=safe_deserialize, response_serializer=handler.response_serializer
    )


class GuardInterceptor(HandlerInterceptor):
    """API keys from the call's metadata (authorization: Bearer / x-api-key), and malformed requests."""

    def __init__(
        self,
        keys: ApiKeys,
        tolerant_methods: Mapping[str, str] | None = None,
        on_reject: Callable[[str], None] | None = None,
    ) -> None:
        self.keys = keys
        self.tolerant_methods = dict(tolerant_methods or {})  # "/pkg.Service/Method" -> its request type
        self.on_reject = on_reject

    def wrap(self, handler: grpc.RpcMethodHandler, details: grpc.HandlerCallDetails) -> grpc.RpcMethodHandler:
        method: str = details.method
        if self.keys.enabled and not self.keys.method_exempt(method):
            metadata = {k.lower(): v for k, v in (details.invocation_metadata or ()) if isinstance(v, str)}
            try:
                self.keys.check(metadata)
            except ServiceError as error:
                if self.on_reject is not None:
                    self.on_reject(method)
                return _aborting(handler, error.kind.grpc_code, error.message)
        if method in self.tolerant_methods:
            return _tolerant(handler, self.tolerant_methods[method])
        return handler
