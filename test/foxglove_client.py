"""A minimal client of the Foxglove WebSocket protocol, stdlib + protobuf only.

What a Foxglove app does, as far as the tests need it: the RFC 6455 handshake offering the subprotocols
"foxglove.sdk.v1" and "foxglove.websocket.v1" (one protocol under two names: foxglove-sdk's server accepts
only the first, which the Foxglove app has offered since 2025; older servers speak the second), the
server's JSON text messages (serverInfo, advertise, unadvertise, status), `subscribe` / `unsubscribe` sent
as JSON, and binary MessageData frames (opcode 0x01, uint32 subscription id, uint64 log time, payload)
decoded with the schema the channel's advertisement carries: protobuf (a base64 FileDescriptorSet)
through google.protobuf (installed with onnx), json as JSON. No `websockets` package here (it is
neither in .venv nor a dependency of foxglove-sdk).

    with FoxgloveClient("127.0.0.1", port) as client:
        channel = client.wait_for_channel("/perception/detections/annotations", timeout=10)
        sub = client.subscribe(channel["id"])
        log_time, message = client.next_message(sub, timeout=10)   # decoded: a protobuf message or a dict
"""
from __future__ import annotations

import base64
import hashlib
import json
import os
import socket
import struct
import time
from typing import Any

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
_GUID = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11"
OP_TEXT, OP_BINARY, OP_CLOSE, OP_PING, OP_PONG, OP_CONTINUATION = 0x1, 0x2, 0x8, 0x9, 0xA, 0x0
MESSAGE_DATA = 0x01  # binary server message opcode of the Foxglove protocol


class FoxgloveClient:
    def __init__(self, host: str, port: int, timeout: float = 10.0) -> None:
        self.sock = socket.create_connection((host, port), timeout=timeout)
        self.channels: dict[int, dict[str, Any]] = {}
        self.server_info: dict[str, Any] | None = None
        self.statuses: list[dict[str, Any]] = []
        self._pending: list[tuple[int, int, bytes]] = []  # MessageData frames read while waiting for others
        self._next_sub = 1
        self._decoders: dict[int, Any] = {}
        self._handshake(host, port)

    # --- RFC 6455 ---------------------------------------------------------------------------------
    def _handshake(self, host: str, port: int) -> None:
        key = base64.b64encode(os.urandom(16)).decode()
        request = (f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                   f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                   f"Sec-WebSocket-Protocol: {', '.join(SUBPROTOCOLS)}\r\n\r\n")
        self.sock.sendall(request.encode())
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(1)
            if not chunk:
                raise ConnectionError(f"server closed during the handshake: {head!r}")
            head += chunk
        lines = head.decode("latin-1").split("\r\n")
        if " 101 " not in lines[0] + " ":
            raise ConnectionError(f"no upgrade: {lines[0]}")
        headers = {k.strip().lower(): v.strip() for k, _, v in (line.partition(":") for line in lines[1:] if line)}
        accept = base64.b64encode(hashlib.sha1((key + _GUID).encode()).digest()).decode()
        if headers.get("sec-websocket-accept") != accept:
            raise ConnectionError(f"bad Sec-WebSocket-Accept {headers.get('sec-websocket-accept')!r}")
        self.subprotocol = headers.get("sec-websocket-protocol")
        if self.subprotocol not in SUBPROTOCOLS:
            raise ConnectionError(f"server chose subprotocol {self.subprotocol!r}")

    def _exact(self, n: int) -> bytes:
        data = b""
        while len(data) < n:
            chunk = self.sock.recv(n - len(data))
            if not chunk:
                raise ConnectionError("server closed the connection")
            data += chunk
        return data

    def _frame(self) -> tuple[int, bool, bytes]:
        b0, b1 = self._exact(2)
        length = b1 & 0x7F
        if length == 126:
            (length,) = struct.unpack(">H", self._exact(2))
        elif length == 127:
            (length,) = struct.unpack(">Q", self._exact(8))
        mask = self._exact(4) if b1 & 0x80 else b""
        payload = self._exact(length)
        if mask:
            payload = bytes(c ^ mask[i % 4] for i, c in enumerate(payload))
        return b0 & 0x0F, bool(b0 & 0x80), payload

    def _send(self, opcode: int, payload: bytes) -> None:
        mask = os.urandom(4)
        n = len(payload)
        head = bytes([0x80 | opcode])
        if n < 126:
            head += bytes([0x80 | n])
        elif n < 1 << 16:
            head += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            head += bytes([0x80 | 127]) + struct.pack(">Q", n)
        self.sock.sendall(head + mask + bytes(c ^ mask[i % 4] for i, c in enumerate(payload)))

    def _message(self, timeout: float) -> tuple[int, bytes]:
        """The next whole data message (text or binary), answering pings; socket.timeout when none comes."""
        self.sock.settimeout(max(0.01, timeout))
        opcode, fin, payload = self._frame()
        while True:
            if opcode == OP_PING:
                self._send(OP_PONG, payload)
            elif opcode == OP_CLOSE:
                raise ConnectionError(f"server closed the connection: {payload[2:].decode(errors='replace')}")
            elif opcode in (OP_TEXT, OP_BINARY):
                while not fin:  # fragmented: continuation frames follow
                    _, fin, more = self._frame()
                    payload += more
                return opcode, payload
            opcode, fin, payload = self._frame()

    # --- Foxglove protocol -------------------------------------------------------------------------
    def _pump(self, timeout: float) -> None:
        """Read one message: a JSON one updates the state, a MessageData frame is queued."""
        opcode, payload = self._message(timeout)
        if opcode == OP_BINARY:
            if payload and payload[0] == MESSAGE_DATA:
                sub, log_time = struct.unpack_from("<IQ", payload, 1)
                self._pending.append((sub, log_time, payload[13:]))
            return
        message = json.loads(payload)
        op = message.get("op")
        if op == "serverInfo":
            self.server_info = message
        elif op == "advertise":
            self.channels.update({c["id"]: c for c in message["channels"]})
        elif op == "unadvertise":
            for channel_id in message["channelIds"]:
                self.channels.pop(channel_id, None)
        elif op == "status":
            self.statuses.append(message)

    def _until(self, found, timeout: float, what: str) -> Any:
        deadline = time.monotonic() + timeout
        while True:
            result = found()
            if result is not None:
                return result
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise AssertionError(f"no {what} within {timeout} s; channels: "
                                     f"{sorted(c['topic'] for c in self.channels.values())}")
            try:
                self._pump(remaining)
            except socket.timeout:
                pass

    def wait_for_channel(self, topic: str, timeout: float = 10.0) -> dict[str, Any]:
        """The advertisement of `topic` (id, topic, encoding, schemaName, schema, schemaEncoding)."""
        return self._until(lambda: next((c for c in self.channels.values() if c["topic"] == topic), None),
                           timeout, f"advertisement of {topic}")

    def subscribe(self, channel_id: int) -> int:
        sub = self._next_sub
        self._next_sub += 1
        self._decoders[sub] = decoder(self.channels[channel_id])
        self._send(OP_TEXT, json.dumps({"op": "subscribe",
                                        "subscriptions": [{"id": sub, "channelId": channel_id}]}).encode())
        return sub

    def unsubscribe(self, sub: int) -> None:
        self._send(OP_TEXT, json.dumps({"op": "unsubscribe", "subscriptionIds": [sub]}).encode())

    def next_message(self, sub: int, timeout: float = 10.0) -> tuple[int, Any]:
        """(log time ns, decoded message) of the next MessageData of subscription `sub`."""
        def take() -> tuple[int, Any] | None:
            for i, (got, log_time, payload) in enumerate(self._pending):
                if got == sub:
                    del self._pending[i]
                    return log_time, self._decoders[sub](payload)
            return None

        return self._until(take, timeout, f"message on subscription {sub}")

    def close(self) -> None:
        try:
            self._send(OP_CLOSE, struct.pack(">H", 1000))
        except OSError:
            pass
        self.sock.close()

    def __enter__(self) -> "FoxgloveClient":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def decoder(channel: dict[str, Any]):
    """payload bytes -> message, from the schema the advertisement carries (not from foxglove-sdk)."""
    if channel["encoding"] == "json":
        return lambda payload: json.loads(payload)
    if channel["encoding"] != "protobuf" or channel.get("schemaEncoding", "protobuf") != "protobuf":
        raise ValueError(f"{channel['topic']}: no decoder for {channel['encoding']} / {channel.get('schemaEncoding')}")
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))
    return cls.FromString
