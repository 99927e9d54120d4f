"""A streaming multipart/form-data reader with limits enforced while the body arrives.

Starlette's form parser bounds only non-file parts and spools files of any size to disk; here every
part is counted as its bytes arrive, so an oversized image or body is refused (413) after at most
one chunk past its limit, never after it was read whole.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any

from python_multipart.multipart import MultipartParser, parse_options_header

from service.errors import ServiceError, bad_request, too_large, unsupported

MAX_FIELD_BYTES = 64 * 1024  # a non-file part (boxes, top_k) is a few hundred bytes
MAX_PARTS = 32  # the default of ServiceSettings.max_form_parts
FILE_FIELD = "images"


@dataclass
class Part:
    name: str
    filename: str | None
    content_type: str | None
    data: bytearray = field(default_factory=bytearray)


@dataclass
class Form:
    files: dict[str, list[Part]] = field(default_factory=dict)
    fields: dict[str, list[str]] = field(default_factory=dict)


class _Collector:
    def __init__(self, max_file_bytes: int, max_parts: int = MAX_PARTS) -> None:
        self.max_file_bytes = max_file_bytes
        self.max_parts = max_parts
        self.parts: list[Part] = []
        self._header_name = bytearray()
        self._header_value = bytearray()
        self._headers: dict[bytes, bytes] = {}
        self._current: Part | None = None
        self.ended = False

    def callbacks(self) -> Any:
        return {
            "on_part_begin": self.on_part_begin,
            "on_header_field": lambda d, s, e: self._header_name.extend(d[s:e]),
            "on_header_value": lambda d, s, e: self._header_value.extend(d[s:e]),
            "on_header_end": self.on_header_end,
            "on_headers_finished": self.on_headers_finished,
            "on_part_data": self.on_part_data,
            "on_end": self.on_end,
        }

    def on_end(self) -> None:
        self.ended = True

    def on_part_begin(self) -> None:
        self._headers = {}
        if len(self.parts) >= self.max_parts:
            raise bad_request(
                f"the form has more than {self.max_parts} parts: send 2-10 images and at most boxes and top_k"
            )

    def on_header_end(self) -> None:
        self._headers[bytes(self._header_name).lower()] = bytes(self._header_value)
        self._header_name.clear()
        self._header_value.clear()

    def on_headers_finished(self) -> None:
        _, options = parse_options_header(self._headers.get(b"content-disposition", b""))
        if b"name" not in options:
            raise bad_request('a form part has no Content-Disposition name: name the files "images"')
        name = options[b"name"].decode("utf-8", "replace")
        filename = options.get(b"filename")
        if filename is None and name == FILE_FIELD:  # an image sent as a plain field is still an image
            filename = b""
        content_type = self._headers.get(b"content-type")
        self._current = Part(
            name,
            None if filename is None else filename.decode("utf-8", "replace"),
            None if content_type is None else content_type.decode("latin-1"),
        )
        self.parts.append(self._current)

    def on_part_data(self, data: bytes, start: int, end: int) -> None:
        part = self._current
        assert part is not None
        part.data.extend(data[start:end])
        if part.filename is not None:
            if len(part.data) > self.max_file_bytes:
                index = sum(1 for p in self.parts if p.filename is not None) - 1
                raise too_large(
                    f"image {index} ({part.filename!r}) is over the limit of {self.max_file_bytes} bytes: "
                    "send a smaller file"
                )
        elif len(part.data) > MAX_FIELD_BYTES:
            raise bad_request(f"form field {part.name!r} is over {MAX_FIELD_BYTES} bytes")


async def read_form(
    content_type: str | None,
    content_length: str | None,
    chunks: AsyncIterator[bytes],
    max_file_bytes: int,
    max_body_bytes: int,
    max_parts: int = MAX_PARTS,
) -> Form:
    """Parses a multipart body from its chunks; ServiceError (400 / 413 / 415) on any violation."""
    media_type, params = parse_options_header(content_type or "")
    if media_type != b"multipart/form-data":
        raise unsupported(
            f"send multipart/form-data (got {content_type or 'no Content-Type'}): "
            "curl -F images=@a.jpg -F images=@b.jpg http://HOST/v1/poses"
        )
    boundary = params.get(b"boundary")
    if not boundary:
        raise bad_request("the multipart Content-Type has no boundary")
    if content_length is not None:
        try:
            declared = int(content_length)
        except ValueError as error:
            raise bad_request(f"Content-Length {content_length!r} is not a number") from error
        if declared > max_body_bytes:
            raise too_large(f"the request body has {declared} bytes, over the limit of {max_body_bytes}")
    collector = _Collector(max_file_bytes, max_parts)
    parser = MultipartParser(boundary, collector.callbacks())
    received = 0
    async for chunk in chunks:
        received += len(chunk)
        if received > max_body_bytes:
            raise too_large(f"the request body is over the limit of {max_body_bytes} bytes: send smaller images")
        try:
            parser.write(chunk)
        except ServiceError:
            raise
        except Exception as error:  # python-multipart's parse errors
            raise bad_request(f"the multipart body is malformed: {error}") from error
    try:
        parser.finalize()
    except Exception as error:
        raise bad_request(f"the multipart body is malformed: {error}") from error
    if not collector.ended:
        raise bad_request("the multipart body ended before its closing boundary: send the complete form")
    form = Form()
    for part in collector.parts:
        if part.filename is not None:
            form.files.setdefault(part.name, []).append(part)
        else:
            form.fields.setdefault(part.name, []).append(part.data.decode("utf-8", "replace"))
    return form
