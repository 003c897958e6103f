"""The control socket under abuse (issue 14 item 1): the operator can always get a `status` and a stop in.

Every test drives the real ControlServer over a real Unix socket in a temp dir. Ordering is forced with
events (a handler that blocks until released) and a fake clock for the timeouts: no sleeps, no timings.
"""

from __future__ import annotations

import logging
import socket
from pathlib import Path

import pytest

MAX_CONNECTIONS = 64  # bighand_capture.control.socket_protocol.MAX_CONNECTIONS (32 before issue 14)
MAX_REQUESTS_PER_TURN = 8

from bighand_capture.control.socket_protocol import ControlClient, ControlServer
from bighand_capture.sim.faults import GatedHandler, connect_burst


class FakeClock:
    """CLOCK_MONOTONIC stand-in the test advances by hand (ns)."""

    def __init__(self) -> None:
        self.now_ns = 1_000_000_000

    def __call__(self) -> int:
        return self.now_ns

    def advance_s(self, seconds: float) -> None:
        self.now_ns += int(seconds * 1e9)


@pytest.fixture
def clock() -> FakeClock:
    return FakeClock()


@pytest.fixture
def gated() -> GatedHandler:
    return GatedHandler()


@pytest.fixture
def server(tmp_path: Path, gated: GatedHandler, clock: FakeClock):
    s = ControlServer(tmp_path / "c.sock", gated, idle_timeout_s=60, request_timeout_s=5, clock_ns=clock)
    s.start()
    yield s
    gated.release.set()
    s.stop()


def _connected(path: Path) -> socket.socket:
    s = socket.socket(socket.AF_UNIX)
    s.settimeout(10)
    s.connect(str(path))
    return s


def _read_until_closed(s: socket.socket) -> bytes:
    buf = b""
    try:
        while chunk := s.recv(65536):
            buf += chunk
    except ConnectionResetError:
        pass
    return buf


def test_many_idle_connections_do_not_lock_the_operator_out(server: ControlServer) -> None:
    idle = []
    try:
        for i in range(MAX_CONNECTIONS + 8):  # every one accepted and answered once, then left open
            c = ControlClient(server.path, timeout_s=10).connect()
            assert c.call("status", id=i) == {"cmd": "status"}
            idle.append(c)
        with ControlClient(server.path, timeout_s=10) as operator:
            assert operator.call("status") == {"cmd": "status"}
            assert operator.call("record.stop") == {"cmd": "record.stop"}
        assert server.connections_evicted >= 8
    finally:
        for c in idle:
            c.close()


def test_a_pipelining_client_delays_others_by_a_few_requests_only(server: ControlServer,
                                                                  gated: GatedHandler) -> None:
    n = 2000
    with _connected(server.path) as hog, _connected(server.path) as other:
        hog.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        hog.sendall(b'{"cmd":"status","id":"gate"}\n')
        assert gated.entered.wait(10)  # the server thread is now parked inside the hog's first request
        hog.sendall(b'{"cmd":"status","id":1}\n' * n)  # all of it is buffered before the server reads on
        other.sendall(b'{"cmd":"status","id":"other"}\n')
        gated.release.set()
        buf = b""
        while b"\n" not in buf:
            buf += other.recv(4096)
        assert b'"id":"other"' in buf
        hog_before_other = gated.order.index("other") - 1  # requests of the hog answered first (gate excluded)
        # the other client waits a few turns of the loop, not for the hog's whole backlog
        assert hog_before_other <= 4 * MAX_REQUESTS_PER_TURN, hog_before_other
        got = b""
        while got.count(b"\n") < n + 1:  # and the hog still gets every answer, in order
            got += hog.recv(65536)
        assert got.count(b'"id":1}') == n


def test_connect_burst_queues_instead_of_being_refused(server: ControlServer, gated: GatedHandler) -> None:
    """With the server thread busy, 200 simultaneous connects all land in the listen backlog."""
    socks: list[socket.socket] = []
    with _connected(server.path) as first:
        first.sendall(b'{"cmd":"status","id":"gate"}\n')
        assert gated.entered.wait(10)
        try:
            assert connect_burst(server.path, 200, socks) == 0
        finally:
            gated.release.set()
            for s in socks:
                s.close()
    with ControlClient(server.path) as c:
        assert c.call("status") == {"cmd": "status"}


def test_idle_connection_is_closed_after_the_idle_timeout(server: ControlServer, clock: FakeClock) -> None:
    with ControlClient(server.path, timeout_s=10) as idle, _connected(server.path) as fresh:
        assert idle.call("status") == {"cmd": "status"}
        clock.advance_s(30)
        with ControlClient(server.path, timeout_s=10) as c:  # a turn of the loop, well within the timeout
            c.call("status")
        fresh.sendall(b'{"cmd":"status"}\n')  # keeps `fresh` active at t=30
        assert fresh.recv(4096).endswith(b"\n")
        clock.advance_s(31)  # idle has been quiet 61 s, fresh 31 s
        with ControlClient(server.path, timeout_s=10) as c:
            c.call("status")
        assert idle._sock is not None
        assert _read_until_closed(idle._sock) == b""  # closed by the server
        fresh.sendall(b'{"cmd":"status"}\n')
        assert fresh.recv(4096).endswith(b"\n")  # still served
        assert server.connections_timed_out == 1


def test_unfinished_request_line_times_out_with_an_error(server: ControlServer, clock: FakeClock) -> None:
    with _connected(server.path) as slow:
        slow.sendall(b'{"cmd":"status"}\n')
        assert slow.recv(4096).endswith(b"\n")  # accepted and answered at t=0
        slow.sendall(b'{"cmd":"status","id":')  # and never finishes the line
        clock.advance_s(6)
        with ControlClient(server.path, timeout_s=10) as c:  # its bytes were queued before this request
            c.call("status")
        last = _read_until_closed(slow)
        assert b'"request_timeout"' in last
    with ControlClient(server.path) as c:
        assert c.call("status") == {"cmd": "status"}


@pytest.mark.parametrize(
    ("line", "code"),
    [
        (b"[" * 60_000, "bad_json"),
        (b'{"cmd":"status","x":' + b"[" * 30_000 + b"]" * 30_000 + b"}", "bad_json"),
        (b'{"cmd":"status","id":' + b"9" * 5000 + b"}", "bad_json"),
        (b'{"cmd":"status","id":' + str(2**70).encode() + b"}", "bad_request"),
        (b'{"cmd":"status","id":"' + b"x" * 1000 + b'"}', "bad_request"),
        (b'{"cmd":"status","id":[1,2]}', "bad_request"),
    ],
)
def test_hostile_json_is_a_bad_request_without_a_traceback(server: ControlServer, line: bytes, code: str,
                                                           caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.DEBUG, logger="bighand_capture.control.socket_protocol"):
        with ControlClient(server.path) as c:
            r = c.send_raw(line)
            assert r["ok"] is False and r["error"]["code"] == code, r
            assert "id" not in r
            assert c.call("status") == {"cmd": "status"}
    assert [rec for rec in caplog.records if rec.exc_info or rec.levelno >= logging.ERROR] == []
