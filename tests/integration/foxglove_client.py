"""A minimal client of the Foxglove WebSocket protocol (``foxglove.sdk.v1``, which the
Foxglove SDK's server speaks, and the older ``foxglove.websocket.v1``: the same ops), on
the standard library: the RFC 6455 handshake and frames, the protocol's JSON ops and its
binary message data.  Enough to test that the live view is what the Foxglove app sees:
the server's info, its channels advertised, a subscription, the messages.

    with FoxgloveClient("127.0.0.1", 8765) as c:
        channels = c.channels_until(lambda chs: "/view/robot/state" in chs)
        (sub,) = c.subscribe(channels["/view/robot/state"]["id"])
        c.messages_until(lambda c: c.counts.get(sub, 0) >= 3)
        log_time, payload = c.last[sub]
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import socket
import struct
import time

#: What the client offers, in order; the server picks one.
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
_GUID = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11"


class FoxgloveClient:
    def __init__(self, host: str, port: int, timeout: float = 10.0):
        self.sock = socket.create_connection((host, port), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
                f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                f"Sec-WebSocket-Version: 13\r\n"
                f"Sec-WebSocket-Protocol: {', '.join(SUBPROTOCOLS)}\r\n\r\n"
            ).encode()
        )
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ConnectionError("the server closed during the handshake")
            head += chunk
        head, rest = head.split(b"\r\n\r\n", 1)
        self._buf = bytearray(rest)
        lines = head.decode().split("\r\n")
        if " 101 " not in lines[0] + " ":
            raise ConnectionError(f"no upgrade: {lines[0]}")
        headers = {
            k.strip().lower(): v.strip() for k, _, v in (ln.partition(":") for ln in lines[1:])
        }
        accept = base64.b64encode(hashlib.sha1((key + _GUID).encode()).digest()).decode()
        if headers.get("sec-websocket-accept") != accept:
            raise ConnectionError("a wrong Sec-WebSocket-Accept")
        self.protocol = headers.get("sec-websocket-protocol")
        self.server_info: dict | None = None
        self.channels: dict[str, dict] = {}  # topic → the advertised channel
        # per subscription: how many messages came, and the last (log time, payload);
        # not every message: a check of them all after each frame is quadratic, and a
        # client that falls behind loses messages to the server's bounded queue
        self.counts: dict[int, int] = {}
        self.last: dict[int, tuple[int, bytes]] = {}

    # ------------------------------------------------------------------ frames
    def _read(self, n: int) -> bytes:
        while len(self._buf) < n:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("the server closed the connection")
            self._buf += chunk
        out = bytes(self._buf[:n])
        del self._buf[:n]
        return out

    def _frame(self) -> tuple[int, bytes]:
        opcode, payload = None, b""
        while True:
            b0, b1 = self._read(2)
            length = b1 & 0x7F
            if length == 126:
                (length,) = struct.unpack(">H", self._read(2))
            elif length == 127:
                (length,) = struct.unpack(">Q", self._read(8))
            mask = self._read(4) if b1 & 0x80 else None
            data = self._read(length)
            if mask:
                data = bytes(c ^ mask[i % 4] for i, c in enumerate(data))
            op = b0 & 0x0F
            if op == 0x9:  # ping
                self._send(0xA, data)
                continue
            if op != 0:
                opcode = op
            payload += data
            if b0 & 0x80:  # FIN
                return opcode, payload

    def _send(self, opcode: int, data: bytes) -> None:
        mask = os.urandom(4)
        n = len(data)
        head = bytes([0x80 | opcode])
        if n < 126:
            head += bytes([0x80 | n])
        elif n < 65536:
            head += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            head += bytes([0x80 | 127]) + struct.pack(">Q", n)
        self.sock.sendall(head + mask + bytes(c ^ mask[i % 4] for i, c in enumerate(data)))

    # ----------------------------------------------------------------- protocol
    def poll(self) -> None:
        """One frame: a JSON op (serverInfo, advertise...) or binary message data."""
        opcode, payload = self._frame()
        if opcode == 0x1:
            msg = json.loads(payload)
            if msg.get("op") == "serverInfo":
                self.server_info = msg
            elif msg.get("op") == "advertise":
                for ch in msg["channels"]:
                    self.channels[ch["topic"]] = ch
        elif opcode == 0x2 and payload and payload[0] == 0x01:  # MESSAGE_DATA
            sub, log_time = struct.unpack("<IQ", payload[1:13])
            self.counts[sub] = self.counts.get(sub, 0) + 1
            self.last[sub] = (log_time, payload[13:])
        elif opcode == 0x8:
            raise ConnectionError("the server closed the connection")

    def channels_until(self, done, timeout: float = 30.0) -> dict[str, dict]:
        deadline = time.monotonic() + timeout
        while not done(self.channels):
            if time.monotonic() > deadline:
                raise TimeoutError(f"channels advertised: {sorted(self.channels)}")
            self.poll()
        return self.channels

    def subscribe(self, *channel_ids: int) -> dict[int, int]:
        """Subscribe to channels; returns subscription id → channel id."""
        subs = {i + 1: cid for i, cid in enumerate(channel_ids)}
        body = {
            "op": "subscribe",
            "subscriptions": [{"id": s, "channelId": c} for s, c in subs.items()],
        }
        self._send(0x1, json.dumps(body).encode())
        return subs

    def messages_until(self, done, timeout: float = 30.0) -> None:
        """Read frames until ``done(self)``; TimeoutError naming the count per
        subscription after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while not done(self):
            if time.monotonic() > deadline:
                raise TimeoutError(f"messages per subscription id: {self.counts}")
            self.poll()

    def close(self) -> None:
        try:
            self._send(0x8, b"")
        except OSError:
            pass
        self.sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
