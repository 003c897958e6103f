"""What the live view can count about its clients, and what foxglove-sdk 0.30 does not let it count.

foxglove-sdk keeps one bounded outbox per client (``message_backlog_size`` messages) and, when a slow
client's outbox is full, drops that client's oldest data message (``send_lossy``). It does not count
these drops, does not expose the outboxes to Python (a ``Client`` carries only its ``id``) and does not
say which messages it dropped. All it gives is a log line, ``outbox for client <address> full``, at INFO,
at most once per 30 s for the whole process (one throttle for every client). So the live view reports:

- per client (``ClientLedger``): the topics it subscribed and the messages *offered* to it (published on
  those channels while it was subscribed): an upper bound of what it received, not a delivery count;
- ``SdkOutboxReports``: the SDK's "outbox full" reports per client address, forwarded to Python logging:
  episodes (at least one dropped message each), a lower bound, never a count of dropped messages;
- on the live view's own side (server.py): its bounded hand-over queue's overflow, exact.

A client that must know what it missed reads the gaps in ``CompressedDepth.sequence`` (tests/live does).
"""

from __future__ import annotations

import logging
import re
import threading
from collections import Counter
from collections.abc import Callable
from typing import Any

SDK_OUTBOX_LOGGER = "foxglove.websocket.connected_client.send_lossy"  # foxglove-sdk 0.30's module path
_OUTBOX_FULL = re.compile(r"outbox for client (\S+) full")


class SdkOutboxReports(logging.Handler):
    """Counts foxglove-sdk's "outbox for client <address> full" log reports, per client address.

    ``install`` turns on the SDK's log forwarding (``foxglove.set_log_level``: Rust logs go to Python
    logging; it configures logging only if nothing did, and only its first call in a process counts) and
    attaches the handler to the SDK's send_lossy logger; ``remove`` detaches it.
    """

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.by_client: Counter[str] = Counter()

    def emit(self, record: logging.LogRecord) -> None:
        m = _OUTBOX_FULL.search(record.getMessage())
        if m is not None:
            self.by_client[m.group(1)] += 1

    def install(self, foxglove: Any) -> None:
        foxglove.set_log_level("INFO")
        logger = logging.getLogger(SDK_OUTBOX_LOGGER)
        if logger.getEffectiveLevel() > logging.INFO:
            logger.setLevel(logging.INFO)  # a service at WARNING still gets the reports counted
        logger.addHandler(self)

    def remove(self) -> None:
        logging.getLogger(SDK_OUTBOX_LOGGER).removeHandler(self)


class ClientLedger:
    """Per client id: the topics it subscribed and the messages offered to it on them.

    ``published(topic)`` is the live view's running count of messages handed to the server on ``topic``;
    offered = what it grew by while the client was subscribed. Called from the SDK's threads (subscribe,
    unsubscribe) and the status (snapshot); a client leaves the ledger with its last unsubscribe (the SDK
    unsubscribes every channel of a client that disconnects).
    """

    def __init__(self, published: Callable[[str], int]) -> None:
        self._published = published
        self._lock = threading.Lock()
        self._open: dict[int, dict[str, int]] = {}  # client -> topic -> published count at subscribe
        self._closed: Counter[int] = Counter()  # client -> offered on the topics it unsubscribed from
        self.clients_gone = 0  # clients that unsubscribed from everything (disconnected)

    def subscribe(self, client_id: int, topic: str) -> None:
        with self._lock:
            self._open.setdefault(client_id, {}).setdefault(topic, self._published(topic))

    def unsubscribe(self, client_id: int, topic: str) -> None:
        with self._lock:
            subs = self._open.get(client_id)
            if subs is None or topic not in subs:
                return
            self._closed[client_id] += self._published(topic) - subs.pop(topic)
            if not subs:
                del self._open[client_id]
                del self._closed[client_id]
                self.clients_gone += 1

    def snapshot(self) -> dict[str, dict[str, Any]]:
        """{client id: {"topics": [...], "offered": messages}} for the clients subscribed now."""
        with self._lock:
            return {str(cid): {"topics": sorted(subs),
                               "offered": self._closed[cid] + sum(self._published(t) - n for t, n in subs.items())}
                    for cid, subs in self._open.items()}
