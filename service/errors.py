"""The errors a request can end in, each with its HTTP status, gRPC code and JSON code.

The engine raises `ServiceError`s; the REST app and the gRPC servicer only translate them, so both
transports report the same failure the same way.
"""

from __future__ import annotations

import enum

import grpc


class ErrorKind(enum.Enum):
    # value: (HTTP status, gRPC status code, JSON code)
    BAD_REQUEST = (400, grpc.StatusCode.INVALID_ARGUMENT, "bad_request")
    UNAUTHENTICATED = (401, grpc.StatusCode.UNAUTHENTICATED, "unauthenticated")
    REQUEST_TIMEOUT = (408, grpc.StatusCode.DEADLINE_EXCEEDED, "request_timeout")
    INVALID_ARGUMENT = (422, grpc.StatusCode.INVALID_ARGUMENT, "invalid_argument")
    TOO_LARGE = (413, grpc.StatusCode.INVALID_ARGUMENT, "payload_too_large")
    UNSUPPORTED_MEDIA = (415, grpc.StatusCode.INVALID_ARGUMENT, "unsupported_media_type")
    OVERLOADED = (429, grpc.StatusCode.RESOURCE_EXHAUSTED, "overloaded")
    UNAVAILABLE = (503, grpc.StatusCode.UNAVAILABLE, "unavailable")
    DEADLINE_EXCEEDED = (504, grpc.StatusCode.DEADLINE_EXCEEDED, "deadline_exceeded")
    INTERNAL = (500, grpc.StatusCode.INTERNAL, "internal")

    @property
    def http_status(self) -> int:
        return self.value[0]

    @property
    def grpc_code(self) -> grpc.StatusCode:
        return self.value[1]

    @property
    def code(self) -> str:
        return self.value[2]


class ServiceError(Exception):
    """A failure the caller is told about: a kind and a message saying what to change."""

    def __init__(self, kind: ErrorKind, message: str, retry_after_s: int | None = None) -> None:
        super().__init__(message)
        self.kind = kind
        self.message = message
        self.retry_after_s = retry_after_s

    def __repr__(self) -> str:
        return f"ServiceError({self.kind.name}, {self.message!r})"


def bad_request(message: str) -> ServiceError:
    return ServiceError(ErrorKind.BAD_REQUEST, message)


def invalid(message: str) -> ServiceError:
    return ServiceError(ErrorKind.INVALID_ARGUMENT, message)


def too_large(message: str) -> ServiceError:
    return ServiceError(ErrorKind.TOO_LARGE, message)


def unsupported(message: str) -> ServiceError:
    return ServiceError(ErrorKind.UNSUPPORTED_MEDIA, message)
