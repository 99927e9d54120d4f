"""REST transport of the client: POST /v1/poses (multipart), GET /v1/model and /readyz, sync and async (httpx)."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

import httpx

from service.client.inputs import ImageInput, Request, bad_input, build_request
from service.client.results import PoseEstimate, PoseServiceError, from_json

DEFAULT_URL = "http://127.0.0.1:8000"
# The client waits this long past the request's own deadline for the server's 504 before giving up itself.
_DEADLINE_MARGIN_S = 5.0


def _base_url(url: str) -> str:
    url = url.strip().rstrip("/")
    if not url.startswith(("http://", "https://")):
        raise bad_input(f"the REST url must start with http:// or https://, got {url!r} (e.g. {DEFAULT_URL})")
    return url


def _multipart(request: Request) -> tuple[list[tuple[str, tuple[Any, ...]]], dict[str, str]]:
    files: list[tuple[str, tuple[Any, ...]]] = [
        ("images", (name, data, "application/octet-stream"))
        for name, data in zip(request.names, request.images, strict=True)
    ]
    fields: dict[str, str] = {}
    if request.boxes is not None:
        fields["boxes"] = json.dumps(request.boxes)
    if request.top_k is not None:
        fields["top_k"] = str(request.top_k)
    if request.geometry:  # only when on: a server from before the switch refuses unknown fields
        fields["geometry"] = "on"
    return files, fields


def _headers(base: Mapping[str, str], timeout_s: float | None, request_id: str | None) -> dict[str, str]:
    headers = dict(base)
    if timeout_s is not None:
        if timeout_s <= 0:
            raise bad_input(f"timeout must be > 0 seconds, got {timeout_s}")
        headers["X-Request-Timeout-Ms"] = f"{timeout_s * 1000:.0f}"
    if request_id:
        headers["X-Request-ID"] = request_id
    return headers


def _error(response: httpx.Response) -> PoseServiceError:
    retry = response.headers.get("retry-after")
    try:
        body = response.json()["error"]
        code, message, rid = body["code"], body["message"], body.get("request_id", "")
    except (ValueError, KeyError, TypeError):
        code, message = "http_error", response.text[:300] or response.reason_phrase
        rid = response.headers.get("x-request-id", "")
    return PoseServiceError(
        code, message, status=response.status_code, request_id=rid, retry_after_s=float(retry) if retry else None
    )


def _transport_error(url: str, error: httpx.HTTPError) -> PoseServiceError:
    if isinstance(error, httpx.TimeoutException):
        return PoseServiceError("timeout", f"no answer from {url} in time ({type(error).__name__})")
    return PoseServiceError("connection", f"cannot reach the pose service at {url}: {error}")


def _answer(response: httpx.Response, names: list[str]) -> PoseEstimate:
    if response.status_code != 200:
        raise _error(response)
    try:
        body = response.json()
    except ValueError as error:
        raise PoseServiceError("bad_response", f"the server answered non-JSON: {response.text[:200]!r}") from error
    return from_json(body, names)


class RestClient:
    """Synchronous REST client. `with RestClient(url) as client: client.estimate(["a.jpg", "b.jpg"])`."""

    transport = "rest"

    def __init__(
        self, url: str = DEFAULT_URL, timeout_s: float = 60.0, headers: Mapping[str, str] | None = None, **httpx_args
    ) -> None:
        self.url = _base_url(url)
        self.timeout_s = timeout_s
        self._headers = dict(headers or {})
        self._http = httpx.Client(base_url=self.url, timeout=timeout_s, **httpx_args)

    def estimate(
        self,
        images: Sequence[ImageInput],
        boxes: Any = None,
        top_k: int | None = None,
        timeout_s: float | None = None,
        request_id: str | None = None,
        geometry: bool = False,
    ) -> PoseEstimate:
        request = build_request(images, boxes, top_k, geometry)
        files, fields = _multipart(request)
        headers = _headers(self._headers, timeout_s, request_id)
        wait = self.timeout_s if timeout_s is None else timeout_s + _DEADLINE_MARGIN_S
        try:
            response = self._http.post("/v1/poses", files=files, data=fields, headers=headers, timeout=wait)
        except httpx.HTTPError as error:
            raise _transport_error(self.url, error) from error
        return _answer(response, request.names)

    def model(self) -> dict[str, Any]:
        """GET /v1/model: name, version, conventions and the limits a client must respect."""
        try:
            response = self._http.get("/v1/model", headers=self._headers)
        except httpx.HTTPError as error:
            raise _transport_error(self.url, error) from error
        if response.status_code != 200:
            raise _error(response)
        return response.json()

    def ready(self) -> bool:
        try:
            return self._http.get("/readyz", headers=self._headers).status_code == 200
        except httpx.HTTPError:
            return False

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> RestClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class AsyncRestClient:
    """Asynchronous REST client: `async with AsyncRestClient(url) as client: await client.estimate([...])`."""

    transport = "rest"

    def __init__(
        self, url: str = DEFAULT_URL, timeout_s: float = 60.0, headers: Mapping[str, str] | None = None, **httpx_args
    ) -> None:
        self.url = _base_url(url)
        self.timeout_s = timeout_s
        self._headers = dict(headers or {})
        self._http = httpx.AsyncClient(base_url=self.url, timeout=timeout_s, **httpx_args)

    async def estimate(
        self,
        images: Sequence[ImageInput],
        boxes: Any = None,
        top_k: int | None = None,
        timeout_s: float | None = None,
        request_id: str | None = None,
        geometry: bool = False,
    ) -> PoseEstimate:
        request = build_request(images, boxes, top_k, geometry)
        files, fields = _multipart(request)
        headers = _headers(self._headers, timeout_s, request_id)
        wait = self.timeout_s if timeout_s is None else timeout_s + _DEADLINE_MARGIN_S
        try:
            response = await self._http.post("/v1/poses", files=files, data=fields, headers=headers, timeout=wait)
        except httpx.HTTPError as error:
            raise _transport_error(self.url, error) from error
        return _answer(response, request.names)

    async def model(self) -> dict[str, Any]:
        try:
            response = await self._http.get("/v1/model", headers=self._headers)
        except httpx.HTTPError as error:
            raise _transport_error(self.url, error) from error
        if response.status_code != 200:
            raise _error(response)
        return response.json()

    async def ready(self) -> bool:
        try:
            return (await self._http.get("/readyz", headers=self._headers)).status_code == 200
        except httpx.HTTPError:
            return False

    async def close(self) -> None:
        await self._http.aclose()

    async def __aenter__(self) -> AsyncRestClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()
