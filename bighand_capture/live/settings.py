"""The ``[live]`` section of the service config: the Foxglove WebSocket live view (off by default)."""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass
from typing import Any

DEFAULT_HOST = "127.0.0.1"  # the Foxglove app's default connection is ws://localhost:8765
DEFAULT_PORT = 8765


class LiveUnavailable(OSError):
    """The live view is configured but cannot run (the ``live`` extra is not installed, the port is taken):
    the service does not start (an OSError, like a control socket that cannot be made)."""


@dataclass(frozen=True)
class LiveConfig:
    """Where the live server listens and how much it sends.

    ``host`` is an IP address literal (the systemd unit allows exactly it: IPAddressAllow), loopback by
    default; reach it from another machine through an SSH tunnel (docs/OPERATIONS.md), not by opening it.
    ``port`` 0 takes any free port (tests). ``preview_hz`` caps /camera/depth/preview (Hz);
    ``queue_items`` bounds the hand-over from the capture threads to the live thread (a full queue drops and
    counts); ``client_backlog`` is the messages the server buffers per client (the oldest data message is
    dropped when a slow client's buffer is full).
    """

    enabled: bool = False
    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT
    preview_hz: float = 15.0
    preview_downsample: int = 4
    queue_items: int = 64
    client_backlog: int = 64


def parse_live(section: Any) -> LiveConfig:
    """Validate the ``[live]`` table (``section``: the config parser's typed section reader)."""
    host = section.string("host", DEFAULT_HOST)
    try:
        ipaddress.ip_address(host)
    except ValueError:
        raise section.error("host", f"{host!r} is not an IP address (use 127.0.0.1 or ::1; the systemd "
                                    "unit allows exactly this address)") from None
    return LiveConfig(
        enabled=section.boolean("enabled", False),
        host=host,
        port=int(section.number("port", DEFAULT_PORT, minimum=0, maximum=65535, integer=True)),
        preview_hz=float(section.number("preview_hz", 15.0, minimum=0.1, maximum=120.0)),
        preview_downsample=int(section.number("preview_downsample", 4, minimum=1, maximum=64, integer=True)),
        queue_items=int(section.number("queue_items", 64, minimum=4, maximum=100_000, integer=True)),
        client_backlog=int(section.number("client_backlog", 64, minimum=4, maximum=100_000, integer=True)),
    )
