"""Live view: the service's channels over the Foxglove WebSocket protocol (``[live]``, off by default).

``settings`` holds the config section (no foxglove import); ``server`` the server itself, which needs the
optional ``live`` extra (foxglove-sdk). See docs/OPERATIONS.md for reaching it over an SSH tunnel.
"""

from bighand_capture.live.settings import LiveConfig, parse_live

__all__ = ["LiveConfig", "parse_live"]
