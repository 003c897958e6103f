"""The control socket: a Unix stream socket speaking JSON lines, and its client.

Protocol (one JSON object per line, UTF-8, each request answered by exactly one response line, in order)::

    -> {"cmd": "status"}
    <- {"ok": true, "result": {...status...}}
    -> {"cmd": "record.start", "subject": "s01", "session": "day1", "mode": "schemed"}
    -> {"cmd": "record.stop"}
    -> {"cmd": "mark", "text": "subject sneezed"}
    -> {"cmd": "protocol"}                       (the capture protocol's coverage and next prompt;
    -> {"cmd": "protocol", "subject": "s01", "mode": "random"}     docs/PROTOCOL.md)
    <- {"ok": false, "error": {"code": "bad_request", "message": "subject: ..."}}

An optional ``"id"`` (a string of at most ``MAX_ID_CHARS`` characters or an int64) in a request is echoed in
its response. A malformed line (including JSON nested deeper than the parser allows, or numbers too long to
convert), an unknown command or a bad argument gets an error response and the connection (and the service)
carries on; a line longer than ``MAX_LINE_BYTES`` closes that connection only.

Fairness and lock-out (an operator must always be able to ``status`` and ``record stop``): each turn of the
serving loop answers at most ``MAX_REQUESTS_PER_TURN`` requests per connection (round robin, so one client
pipelining thousands of requests delays the others by a few requests, not by its whole backlog) and reads
no more from a connection while it still has a complete request waiting. A connection that sends no complete
request for ``idle_timeout_s``, or leaves a request line unfinished for ``request_timeout_s``, is closed.
When ``MAX_CONNECTIONS`` are open a new connection is still accepted: the connection that has been quiet
longest is closed to make room, so idle or hostile connections can never lock the operator out. The listen
backlog is the kernel's maximum (``socket.SOMAXCONN``), so a burst of simultaneous connects queues instead of
being refused.

Security: the socket is bound under umask 0177 (so it is 0600, owner only, from the moment it exists),
then given the configured group and mode (default 0660), inside a runtime directory (systemd's
RuntimeDirectory=, mode 0750), so only the service user and the capture group can talk to it. There is
deliberately no TCP listener. One service per socket: an exclusive flock(2) on ``<socket>.lock`` is held
while serving, so a second service refuses to start (naming the holder's pid) instead of taking the socket
over, and a socket file left by a crashed service (whose lock the kernel released) is replaced.

Why hand-written instead of socketserver: one selector thread serving every connection keeps the service
at a fixed thread count (DESIGN.md 2: one control-server thread) and lets stop() return promptly.
"""

from __future__ import annotations

import errno
import fcntl
import grp
import json
import logging
import math
import os
import selectors
import socket
import stat
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from bighand_capture.control.peercred import PeerCredentials, peer_credentials

log = logging.getLogger(__name__)

MAX_LINE_BYTES = 64 * 1024
MAX_CONNECTIONS = 64
MAX_REQUESTS_PER_TURN = 8  # requests answered per connection per loop turn (fairness between clients)
MAX_ACCEPTS_PER_TURN = 64  # connections accepted per loop turn (a connect flood cannot starve the others)
IDLE_TIMEOUT_S = 300.0  # a connection without a complete request for this long is closed
REQUEST_TIMEOUT_S = 10.0  # an unfinished request line must be completed within this (slow-loris guard)
MAX_ID_CHARS = 256
INT64_MAX = 2**63 - 1
# Responses waiting for a client that sends requests but does not read the answers: past this the
# connection is closed (counted in bad_requests), so a stuck client cannot grow the service's memory.
MAX_OUTBUF_BYTES = 1024 * 1024
BEAT_INTERVAL_S = 1.0  # the serving loop turns at least this often even when idle (watchdog liveness)

Handler = Callable[[dict[str, Any]], dict[str, Any]]


class ControlError(Exception):
    """A request the service refuses; becomes an error response with ``code`` and ``message``."""

    def __init__(self, code: str, message: str) -> None:
        self.code = code
        self.message = message
        super().__init__(f"{code}: {message}")


class ControlClientError(Exception):
    """The client could not talk to the service, or the service answered with an error."""

    def __init__(self, message: str, code: str | None = None) -> None:
        self.code = code
        super().__init__(message)


def _finite(obj: Any) -> Any:
    """JSON has no NaN/Infinity: such values (a clock not yet fitted, an empty percentile) become null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def _encode(obj: dict[str, Any]) -> bytes:
    try:
        text = json.dumps(obj, separators=(",", ":"), allow_nan=False, default=str)
    except ValueError:
        text = json.dumps(_finite(obj), separators=(",", ":"), allow_nan=False, default=str)
    return (text + "\n").encode()


def _parse(line: bytes) -> Any:
    """Decode one request line; any input the JSON parser cannot take is a ``bad_json`` ControlError.

    RecursionError (nesting deeper than the parser's stack) and ValueError (an integer past Python's
    digit limit) are the client's fault, not internal errors: no traceback is logged for them.
    """
    try:
        return json.loads(line.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ControlError("bad_json", f"request is not valid JSON: {exc}") from None
    except RecursionError:
        raise ControlError("bad_json", "request is nested too deeply to parse") from None
    except ValueError as exc:  # e.g. "Exceeds the limit (4300 digits) for integer string conversion"
        raise ControlError("bad_json", f"request has a value that cannot be converted: {exc}") from None


def _check_id(req_id: Any) -> None:
    """An ``id`` is echoed back, so it must be small: a string of <= MAX_ID_CHARS characters or an int64."""
    if req_id is None:
        return
    if isinstance(req_id, bool) or not isinstance(req_id, (str, int)):
        raise ControlError("bad_request", f"'id' must be a string or an integer, not {type(req_id).__name__}")
    if isinstance(req_id, str) and len(req_id) > MAX_ID_CHARS:
        raise ControlError("bad_request", f"'id' is {len(req_id)} characters long; at most {MAX_ID_CHARS}")
    if isinstance(req_id, int) and not -INT64_MAX - 1 <= req_id <= INT64_MAX:
        raise ControlError("bad_request", "'id' integer does not fit in 64 bits")


QUIET_COMMANDS = frozenset({"status", "ping"})
"""Commands not logged with their sender (a dashboard asks for the status every second)."""


def handle_line(line: bytes, handler: Handler, peer: PeerCredentials | None = None) -> dict[str, Any]:
    """Parse one request line and run it; every failure becomes an error response (never an exception).

    ``peer``: who sent it (the kernel's SO_PEERCRED of the connection): every command but the status
    queries is logged with it, so a lab knows who stopped a recording on a shared machine.
    """
    req_id: Any = None
    try:
        request = _parse(line)
        if not isinstance(request, dict):
            raise ControlError("bad_request", "request must be a JSON object like {\"cmd\": \"status\"}")
        _check_id(request.get("id"))
        req_id = request.get("id")
        cmd = request.get("cmd")
        if not isinstance(cmd, str):
            raise ControlError("bad_request", "missing string field 'cmd'")
        if cmd not in QUIET_COMMANDS:
            log.info("control: %s from %s", cmd[:40], peer.describe() if peer is not None else "an unknown peer")
        result = handler(request)
        response: dict[str, Any] = {"ok": True, "result": result}
    except ControlError as exc:
        response = {"ok": False, "error": {"code": exc.code, "message": exc.message}}
    except Exception as exc:  # a bug in a handler must not take the service down: report it
        log.exception("control handler failed")
        response = {"ok": False, "error": {"code": "internal", "message": f"{type(exc).__name__}: {exc}"}}
    if req_id is not None:
        response["id"] = req_id
    return response


class _Conn:
    __slots__ = ("sock", "inbuf", "outbuf", "last_request_ns", "peer")

    def __init__(self, sock: socket.socket, now_ns: int) -> None:
        self.sock = sock
        self.peer = peer_credentials(sock)  # who connected (kernel-checked): named in the log of its commands
        self.inbuf = bytearray()
        self.outbuf = bytearray()
        self.last_request_ns = now_ns  # accept time, then the time of the last complete request

    def has_request(self) -> bool:
        """True when a complete request line is buffered and waiting to be answered."""
        return b"\n" in self.inbuf


class ControlServer:
    """A Unix-socket JSON-lines server on its own thread; ``handler`` runs on that thread.

    The handler must be quick (it only reads the status snapshot or posts a command to the pipeline).
    ``clock_ns`` (CLOCK_MONOTONIC ns by default) times the idle and request timeouts; tests pass a fake one.
    """

    def __init__(self, path: Path, handler: Handler, *, mode: int = 0o660, group: str | None = None,
                 idle_timeout_s: float = IDLE_TIMEOUT_S, request_timeout_s: float = REQUEST_TIMEOUT_S,
                 clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self.path = Path(path)
        self.handler = handler
        self.mode = mode
        self.group = group
        self.idle_timeout_ns = int(idle_timeout_s * 1e9)
        self.request_timeout_ns = int(request_timeout_s * 1e9)
        self._clock_ns = clock_ns
        self.requests_served = 0
        self.bad_requests = 0
        self.connections_evicted = 0  # closed to make room for a new connection (the quietest one)
        self.connections_timed_out = 0  # closed by the idle or the request timeout
        self._sel = selectors.DefaultSelector()
        self._listener: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop_r, self._stop_w = os.pipe()
        self._stopping = False
        self._conns: dict[int, _Conn] = {}
        self._lock_fd: int | None = None
        self.beat_ns = time.monotonic_ns()  # last turn of the serving loop (at least every BEAT_INTERVAL_S)

    # -- lifecycle -------------------------------------------------------------------------------------

    def start(self) -> None:
        """Create the socket (mode, group) and start serving; raises OSError with a clear message."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock_fd = self._take_lock()
        try:
            self._remove_stale()
            sock = self._bind()
        except BaseException:
            self._release_lock()
            raise
        self._listener = sock
        self._sel.register(sock, selectors.EVENT_READ, "listen")
        self._sel.register(self._stop_r, selectors.EVENT_READ, "stop")
        self._thread = threading.Thread(target=self._serve, name="control", daemon=True)
        self._thread.start()
        log.info("control socket listening on %s (mode %o)", self.path, self.mode)

    def _bind(self) -> socket.socket:
        """Bind and listen under umask 0177 (owner-only from the first instant), then apply group and mode.

        Listening before chown/chmod is safe (only the service user can connect to a 0600 socket) and means
        no other process ever sees a bound-but-not-listening socket it could mistake for a stale one.
        """
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            old_umask = os.umask(0o177)  # process-wide, but only ever tightens what others create meanwhile
            try:
                sock.bind(str(self.path))
            except OSError as exc:
                if exc.errno == errno.EADDRINUSE:
                    raise OSError(errno.EADDRINUSE, f"{self.path} was created by another process while "
                                                    f"starting; is a second service starting?") from None
                raise
            finally:
                os.umask(old_umask)
            sock.listen(socket.SOMAXCONN)  # a connect burst queues instead of being refused
            if self.group is not None:
                try:
                    gid = grp.getgrnam(self.group).gr_gid
                except KeyError:
                    raise OSError(errno.EINVAL, f"control.socket_group {self.group!r} does not exist "
                                                f"(create it: groupadd {self.group})") from None
                os.chown(self.path, -1, gid)
            os.chmod(self.path, self.mode)
            sock.setblocking(False)
        except BaseException:
            sock.close()
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass
            raise
        return sock

    @property
    def lock_path(self) -> Path:
        """The lock file that makes one service per socket (``<socket>.lock``, next to it)."""
        return self.path.with_name(self.path.name + ".lock")

    def _take_lock(self) -> int:
        """flock(LOCK_EX|LOCK_NB) the lock file; refuse, naming the running service's pid, if it is held."""
        old_umask = os.umask(0o177)
        try:
            fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
        finally:
            os.umask(old_umask)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            finally:
                os.close(fd)
            raise OSError(errno.EADDRINUSE, f"another service is already listening on {self.path} "
                                            f"(pid {holder} holds {self.lock_path}); stop it first "
                                            f"(systemctl stop bighand-capture)") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        return fd

    def _release_lock(self) -> None:
        fd, self._lock_fd = self._lock_fd, None
        if fd is not None:
            os.close(fd)  # the lock file itself stays: unlinking it would race with a starting service

    @property
    def alive(self) -> bool:
        """True while the server thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def _remove_stale(self) -> None:
        """Remove a socket file left by a dead service; refuse if a live one answers there."""
        try:
            st = self.path.lstat()
        except FileNotFoundError:
            return
        if not stat.S_ISSOCK(st.st_mode):
            raise OSError(errno.EEXIST, f"{self.path} exists and is not a socket; remove it or choose "
                                        f"another control.socket")
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            probe.connect(str(self.path))
        except (ConnectionRefusedError, FileNotFoundError):
            self.path.unlink(missing_ok=True)
            return
        finally:
            probe.close()
        raise OSError(errno.EADDRINUSE, f"another service is already listening on {self.path}")

    def stop(self) -> None:
        """Stop serving, close every connection and remove the socket file."""
        if self._stopping:
            return
        self._stopping = True
        os.write(self._stop_w, b"x")
        if self._thread is not None:
            self._thread.join(timeout=5)
        for conn in list(self._conns.values()):
            conn.sock.close()
        self._conns.clear()
        if self._listener is not None:
            self._listener.close()
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass
        self._release_lock()
        self._sel.close()
        os.close(self._stop_r)
        os.close(self._stop_w)

    # -- loop -------------------------------------------------------------------------------------------

    def _serve(self) -> None:
        while True:
            self.beat_ns = time.monotonic_ns()  # the watchdog's proof that this thread still turns
            busy = any(c.has_request() for c in self._conns.values())
            for key, events in self._sel.select(timeout=0 if busy else BEAT_INTERVAL_S):
                if key.data == "stop":
                    return
                if key.data == "listen":
                    self._accept()
                else:
                    self._guarded(key.data, self._on_events, events)
            for conn in list(self._conns.values()):
                if conn.has_request():
                    self._guarded(conn, self._answer)
            self._expire()

    def _guarded(self, conn: _Conn, fn: Callable[..., None], *args: Any) -> None:
        """Run one connection's step; an error costs that connection, never the control server."""
        try:
            fn(conn, *args)
        except OSError:
            self._close(conn)
        except Exception:
            log.exception("control: request failed; closing that connection")
            self._close(conn)

    def _on_events(self, conn: _Conn, events: int) -> None:
        if events & selectors.EVENT_READ and not conn.has_request():  # read more once the backlog is answered
            self._read(conn)
        if events & selectors.EVENT_WRITE and conn.sock.fileno() >= 0:
            self._flush(conn)

    def _accept(self) -> None:
        assert self._listener is not None
        for _ in range(MAX_ACCEPTS_PER_TURN):
            try:
                sock, _ = self._listener.accept()
            except BlockingIOError:
                return
            if len(self._conns) >= MAX_CONNECTIONS:
                self._evict_quietest()
            sock.setblocking(False)
            conn = _Conn(sock, self._clock_ns())
            self._conns[sock.fileno()] = conn
            self._sel.register(sock, selectors.EVENT_READ, conn)

    def _evict_quietest(self) -> None:
        """Close the connection that has gone longest without a request, so a new one always gets in."""
        victim = min(self._conns.values(), key=lambda c: c.last_request_ns)
        self.connections_evicted += 1
        log.warning("control: %d connections open; closed the one quiet longest to accept a new one",
                    len(self._conns))
        self._close(victim)

    def _expire(self) -> None:
        """Close connections past the idle timeout, or with a request line left unfinished too long."""
        now = self._clock_ns()
        for conn in list(self._conns.values()):
            quiet_ns = now - conn.last_request_ns
            if conn.has_request():
                continue  # being answered
            if conn.inbuf and quiet_ns > self.request_timeout_ns:
                self.connections_timed_out += 1
                self._refuse(conn, "request_timeout",
                             f"request line not finished within {self.request_timeout_ns / 1e9:g} s")
            elif quiet_ns > self.idle_timeout_ns:
                self.connections_timed_out += 1
                self._close(conn)

    def _refuse(self, conn: _Conn, code: str, message: str) -> None:
        """Answer with one last error (best effort) and close the connection."""
        self.bad_requests += 1
        conn.outbuf += _encode({"ok": False, "error": {"code": code, "message": message}})
        try:
            self._flush(conn)
        except OSError:
            pass
        self._close(conn)

    def _close(self, conn: _Conn) -> None:
        fd = conn.sock.fileno()
        if fd >= 0:
            try:
                self._sel.unregister(conn.sock)
            except (KeyError, ValueError):
                pass
            self._conns.pop(fd, None)
        conn.sock.close()

    def _read(self, conn: _Conn) -> None:
        try:
            data = conn.sock.recv(65536)
        except BlockingIOError:
            return
        if not data:
            self._close(conn)
            return
        conn.inbuf += data
        if not conn.has_request() and len(conn.inbuf) > MAX_LINE_BYTES:
            self._refuse(conn, "line_too_long", f"request longer than {MAX_LINE_BYTES} bytes")

    def _answer(self, conn: _Conn) -> None:
        """Answer up to MAX_REQUESTS_PER_TURN buffered requests of one connection, then flush."""
        for _ in range(MAX_REQUESTS_PER_TURN):
            nl = conn.inbuf.find(b"\n")
            if nl < 0:
                break
            line = bytes(conn.inbuf[:nl])
            del conn.inbuf[: nl + 1]
            conn.last_request_ns = self._clock_ns()
            if not line.strip():
                continue
            response = handle_line(line, self.handler, conn.peer)
            self.requests_served += 1
            if not response["ok"]:
                self.bad_requests += 1
            conn.outbuf += _encode(response)
            if len(conn.outbuf) > MAX_OUTBUF_BYTES:
                self._flush(conn)
                if len(conn.outbuf) > MAX_OUTBUF_BYTES:  # the client does not read its answers
                    self.bad_requests += 1
                    log.warning("control: closing a connection that does not read its responses "
                                "(%d bytes pending)", len(conn.outbuf))
                    self._close(conn)
                    return
        if not conn.has_request() and len(conn.inbuf) > MAX_LINE_BYTES:
            self._refuse(conn, "line_too_long", f"request longer than {MAX_LINE_BYTES} bytes")
            return
        self._flush(conn)

    def _flush(self, conn: _Conn) -> None:
        if conn.sock.fileno() < 0:
            return
        while conn.outbuf:
            try:
                n = conn.sock.send(conn.outbuf)
            except BlockingIOError:
                break
            del conn.outbuf[:n]
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if conn.outbuf else 0)
        try:
            self._sel.modify(conn.sock, events, conn)
        except (KeyError, ValueError):
            pass


class ControlClient:
    """Blocking client for the control socket (used by the status/record/mark commands and tests)."""

    def __init__(self, path: str | os.PathLike[str], timeout_s: float = 5.0) -> None:
        self.path = Path(path)
        self.timeout_s = timeout_s
        self._sock: socket.socket | None = None
        self._buf = bytearray()

    def connect(self) -> ControlClient:
        """Open the connection; raises ControlClientError saying what to check."""
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.settimeout(self.timeout_s)
        try:
            sock.connect(str(self.path))
        except FileNotFoundError:
            sock.close()
            raise ControlClientError(f"no service socket at {self.path}: is the service running? "
                                     f"(systemctl status bighand-capture; or pass --socket/--config)") from None
        except PermissionError:
            sock.close()
            raise ControlClientError(f"permission denied on {self.path}: add your user to the capture group "
                                     f"(usermod -aG bighand $USER, then log in again)") from None
        except ConnectionRefusedError:
            sock.close()
            raise ControlClientError(f"{self.path} exists but nobody is listening: the service is not "
                                     f"running (a stale socket)") from None
        except OSError as exc:
            sock.close()
            raise ControlClientError(f"cannot connect to {self.path}: {exc}") from None
        self._sock = sock
        return self

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> ControlClient:
        return self.connect() if self._sock is None else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def send_raw(self, line: bytes) -> dict[str, Any]:
        """Send one raw line (tests use this for malformed requests) and return the parsed response."""
        if self._sock is None:
            self.connect()
        assert self._sock is not None
        try:
            self._sock.sendall(line if line.endswith(b"\n") else line + b"\n")
            while b"\n" not in self._buf:
                chunk = self._sock.recv(65536)
                if not chunk:
                    raise ControlClientError(f"the service closed the connection on {self.path}")
                self._buf += chunk
        except TimeoutError:
            raise ControlClientError(f"no answer from the service within {self.timeout_s} s") from None
        except OSError as exc:
            raise ControlClientError(f"control socket error: {exc}") from None
        nl = self._buf.find(b"\n")
        line_out = bytes(self._buf[:nl])
        del self._buf[: nl + 1]
        return json.loads(line_out)

    def call(self, cmd: str, **args: Any) -> dict[str, Any]:
        """Send a command and return its ``result``; raises ControlClientError on an error response."""
        response = self.send_raw(_encode({"cmd": cmd, **{k: v for k, v in args.items() if v is not None}}))
        if not response.get("ok"):
            err = response.get("error") or {}
            raise ControlClientError(err.get("message", "unknown error"), code=err.get("code"))
        return response.get("result") or {}
