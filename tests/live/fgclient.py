"""A minimal Foxglove WebSocket protocol client (subprotocol foxglove.sdk.v1) for the live-view tests/bench.

Written here rather than taken from a library: the tests must speak the wire protocol themselves (the
server side is foxglove-sdk; a client from the same SDK would test it against itself). Protocol:
https://github.com/foxglove/ws-protocol/blob/main/docs/spec.md — JSON text messages (serverInfo,
advertise, subscribe) and binary MessageData frames: opcode 0x01, uint32 subscription id, uint64 log
time (ns), payload; all little-endian.
"""

from __future__ import annotations

import base64
import json
import struct
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.sync.client import ClientConnection, connect

SUBPROTOCOL = "foxglove.sdk.v1"
OP_MESSAGE_DATA = 0x01


class FoxgloveClient:
    """Connects, collects the advertised channels, subscribes by topic, decodes MessageData frames."""

    def __init__(self, url: str, *, max_queue: int | None = 16, timeout_s: float = 30.0) -> None:
        self._connect = connect(url, subprotocols=[SUBPROTOCOL], max_size=None, max_queue=max_queue,
                                open_timeout=timeout_s)
        self.ws: ClientConnection = self._connect.__enter__()
        self.timeout_s = timeout_s
        self.channels: dict[str, dict[str, Any]] = {}  # topic -> advertised channel
        self.server_info: dict[str, Any] | None = None
        self._subs: dict[int, str] = {}  # subscription id -> topic
        self._classes: dict[str, Any] = {}

    def close(self) -> None:
        self._connect.__exit__(None, None, None)

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _control(self, msg: dict[str, Any]) -> None:
        op = msg.get("op")
        if op == "serverInfo":
            self.server_info = msg
        elif op == "advertise":
            for ch in msg["channels"]:
                self.channels[ch["topic"]] = ch
        elif op == "unadvertise":
            gone = set(msg["channelIds"])
            self.channels = {t: c for t, c in self.channels.items() if c["id"] not in gone}

    def recv(self) -> tuple[str, int, bytes] | None:
        """The next frame: (topic, log_time_ns, payload) for message data, None for a control message."""
        frame = self.ws.recv(timeout=self.timeout_s)
        if isinstance(frame, str):
            self._control(json.loads(frame))
            return None
        if frame[0] != OP_MESSAGE_DATA:
            return None
        sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
        return self._subs[sub_id], log_time, bytes(frame[13:])

    def wait_channels(self, topics: set[str]) -> None:
        """Read until every topic of ``topics`` is advertised (a timeout raises TimeoutError)."""
        while not topics <= set(self.channels):
            self.recv()

    def subscribe(self, topics: list[str]) -> None:
        subs = []
        for topic in topics:
            sid = len(self._subs) + 1
            self._subs[sid] = topic
            subs.append({"id": sid, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def decode(self, topic: str, payload: bytes) -> Any:
        """Parse ``payload`` with the protobuf schema the server advertised for ``topic``."""
        cls = self._classes.get(topic)
        if cls is None:
            ch = self.channels[topic]
            assert ch["encoding"] == "protobuf" and ch["schemaEncoding"] == "protobuf", ch
            fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(ch["schema"]))
            pool = descriptor_pool.DescriptorPool()
            for fd in fds.file:
                pool.Add(fd)
            cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(ch["schemaName"]))
            self._classes[topic] = cls
        return cls.FromString(payload)

    def collect(self, wanted: dict[str, int]) -> dict[str, list[tuple[int, bytes]]]:
        """Read until ``wanted[topic]`` messages of each topic arrived; returns them per topic."""
        got: dict[str, list[tuple[int, bytes]]] = {t: [] for t in wanted}
        while any(len(got[t]) < n for t, n in wanted.items()):
            m = self.recv()
            if m is not None and m[0] in got:
                got[m[0]].append((m[1], m[2]))
        return got
