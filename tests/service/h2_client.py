"""A raw HTTP/2 connection that speaks just enough gRPC to send a request message slowly (h2 does the framing).

grpcio's own client always sends a message whole; a slow client, or an attacker, need not.
"""

from __future__ import annotations

import socket
import struct
import time

import h2.config
import h2.connection
import h2.events


class SlowGrpcClient:
    def __init__(self, host: str, port: int) -> None:
        self.sock = socket.create_connection((host, port), timeout=10)
        self.conn = h2.connection.H2Connection(h2.config.H2Configuration(client_side=True))
        self.conn.initiate_connection()
        self.sock.sendall(self.conn.data_to_send())
        self.server_settings: dict[int, int] = {}
        self.headers: dict[int, dict[str, str]] = {}
        self.ended: set[int] = set()
        while not self.server_settings:
            self._read(10)

    def close(self) -> None:
        self.sock.close()

    def start_call(self, method: str) -> int:
        """Opens a call to "/package.Service/Method": its headers, no message yet."""
        stream = self.conn.get_next_available_stream_id()
        self.conn.send_headers(
            stream,
            [
                (":method", "POST"),
                (":scheme", "http"),
                (":path", method),
                (":authority", "127.0.0.1"),
                ("content-type", "application/grpc"),
                ("te", "trailers"),
            ],
        )
        self.sock.sendall(self.conn.data_to_send())
        return stream

    @staticmethod
    def message_prefix(length: int) -> bytes:
        """gRPC's length prefix: not compressed, `length` bytes follow."""
        return struct.pack(">BI", 0, length)

    def trickle(self, stream: int, first: bytes, chunk: bytes, every_s: float, give_up_s: float) -> int:
        """Sends `first`, then `chunk` every `every_s` until the server ends the call; the bytes sent."""
        self.conn.send_data(stream, first)
        self.sock.sendall(self.conn.data_to_send())
        sent = len(first)
        end = time.monotonic() + give_up_s
        while stream not in self.ended and time.monotonic() < end:
            self._read(every_s)
            if stream in self.ended:
                break
            self.conn.send_data(stream, chunk)
            self.sock.sendall(self.conn.data_to_send())
            sent += len(chunk)
        return sent

    def _read(self, timeout_s: float) -> None:
        self.sock.settimeout(timeout_s)
        try:
            data = self.sock.recv(65536)
        except TimeoutError:
            return
        if not data:
            raise ConnectionError("the server closed the connection")
        for event in self.conn.receive_data(data):
            if isinstance(event, h2.events.RemoteSettingsChanged):
                self.server_settings.update({int(k): v.new_value for k, v in event.changed_settings.items()})
            elif isinstance(event, h2.events.ResponseReceived | h2.events.TrailersReceived):
                decoded = {_text(k): _text(v) for k, v in event.headers}
                self.headers.setdefault(event.stream_id, {}).update(decoded)
            elif isinstance(event, h2.events.StreamEnded | h2.events.StreamReset):
                self.ended.add(event.stream_id)
        self.sock.sendall(self.conn.data_to_send())  # ACKs of settings and pings


def _text(value: bytes | str) -> str:
    return value.decode() if isinstance(value, bytes) else value
