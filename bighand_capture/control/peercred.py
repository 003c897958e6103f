"""Who is at the other end of a Unix socket: the kernel's SO_PEERCRED (pid, uid, gid).

Why: the control socket is shared by everyone in its group, and on a shared lab machine a second user (or a
second checkout) can reach a service that is not theirs. The credentials come from the kernel, not from the
client, so they are what the log can trust: who sent a control command, and which process holds a socket.
For a connected client socket they name the server process (as it was when it called listen()); on the
server side of an accepted connection, the client.
"""

from __future__ import annotations

import pwd
import socket
import struct
from dataclasses import dataclass

_UCRED = struct.Struct("3i")  # struct ucred {pid_t pid; uid_t uid; gid_t gid;} on Linux


@dataclass(frozen=True)
class PeerCredentials:
    """The peer process of a Unix socket connection, as the kernel recorded it."""

    pid: int
    uid: int
    gid: int

    @property
    def user(self) -> str:
        """The login name of ``uid`` (the number when the user database has none)."""
        try:
            return pwd.getpwuid(self.uid).pw_name
        except KeyError:
            return str(self.uid)

    def describe(self) -> str:
        """E.g. ``pid 4242, user alice (uid 1000)``: for log lines and refusals."""
        return f"pid {self.pid}, user {self.user} (uid {self.uid})"


def peer_credentials(sock: socket.socket) -> PeerCredentials | None:
    """SO_PEERCRED of a connected AF_UNIX socket; None when the platform or socket has none."""
    opt = getattr(socket, "SO_PEERCRED", None)
    if opt is None:
        return None
    try:
        raw = sock.getsockopt(socket.SOL_SOCKET, opt, _UCRED.size)
    except OSError:
        return None
    pid, uid, gid = _UCRED.unpack(raw)
    return PeerCredentials(pid, uid, gid) if pid > 0 else None
