"""The control socket: JSON lines, errors that leave the server running, permissions, stale sockets."""

from __future__ import annotations

import os
import pwd
import socket
import stat
from pathlib import Path
from typing import Any

import pytest

from bighand_capture.control.socket_protocol import (
    MAX_LINE_BYTES,
    ControlClient,
    ControlClientError,
    ControlError,
    ControlServer,
)
from tests.e2e.conftest import wait_for


def handler(req: dict[str, Any]) -> dict[str, Any]:
    if req["cmd"] == "echo":
        return {"echo": req.get("x")}
    if req["cmd"] == "boom":
        raise RuntimeError("handler bug")
    raise ControlError("unknown_command", req["cmd"])


@pytest.fixture
def server(tmp_path: Path):
    s = ControlServer(tmp_path / "run" / "c.sock", handler, mode=0o660)
    s.start()
    yield s
    s.stop()


def test_roundtrip_and_mode(server: ControlServer) -> None:
    assert stat.S_IMODE(os.stat(server.path).st_mode) == 0o660
    with ControlClient(server.path) as c:
        assert c.call("echo", x=3) == {"echo": 3}
        assert c.send_raw(b'{"cmd":"echo","x":1,"id":"a"}') == {"ok": True, "result": {"echo": 1}, "id": "a"}


@pytest.mark.parametrize(
    ("line", "code"),
    [
        (b"not json", "bad_json"),
        (b"[1,2]", "bad_request"),
        (b'{"x":1}', "bad_request"),
        (b'{"cmd":5}', "bad_request"),
        (b'{"cmd":"nope"}', "unknown_command"),
        (b'{"cmd":"boom"}', "internal"),
        (b"\xff\xfe", "bad_json"),
    ],
)
def test_malformed_requests_get_errors_and_the_server_stays_up(server: ControlServer, line: bytes,
                                                               code: str) -> None:
    with ControlClient(server.path) as c:
        r = c.send_raw(line)
        assert r["ok"] is False and r["error"]["code"] == code
        assert c.call("echo", x="still here") == {"echo": "still here"}


def test_several_requests_in_one_packet_answered_in_order(server: ControlServer) -> None:
    with socket.socket(socket.AF_UNIX) as s:
        s.connect(str(server.path))
        s.sendall(b'{"cmd":"echo","x":1}\n\n{"cmd":"echo","x":2}\n')
        buf = b""
        while buf.count(b"\n") < 2:
            buf += s.recv(4096)
    assert [line for line in buf.split(b"\n") if line] == [b'{"ok":true,"result":{"echo":1}}',
                                                           b'{"ok":true,"result":{"echo":2}}']


def test_overlong_line_closes_only_that_connection(server: ControlServer) -> None:
    with socket.socket(socket.AF_UNIX) as s:
        s.connect(str(server.path))
        s.sendall(b"x" * (MAX_LINE_BYTES + 10))
        buf = b""
        while True:
            chunk = s.recv(4096)
            if not chunk:
                break
            buf += chunk
    assert b"line_too_long" in buf
    with ControlClient(server.path) as c:
        assert c.call("echo", x=1) == {"echo": 1}


def test_stale_socket_replaced_and_live_one_refused(tmp_path: Path) -> None:
    path = tmp_path / "c.sock"
    stale = socket.socket(socket.AF_UNIX)
    stale.bind(str(path))
    stale.close()  # the file stays, nobody listens
    s = ControlServer(path, handler)
    s.start()
    try:
        other = ControlServer(path, handler)
        with pytest.raises(OSError, match="already listening"):
            other.start()
    finally:
        s.stop()
    assert not path.exists()


def test_regular_file_in_the_way_refused(tmp_path: Path) -> None:
    p = tmp_path / "c.sock"
    p.write_text("x")
    with pytest.raises(OSError, match="not a socket"):
        ControlServer(p, handler).start()


def test_unknown_group_refused(tmp_path: Path) -> None:
    with pytest.raises(OSError, match="does not exist"):
        ControlServer(tmp_path / "c.sock", handler, group="no-such-group-xyz").start()
    assert not (tmp_path / "c.sock").exists()


def test_client_errors_say_what_to_check(tmp_path: Path) -> None:
    with pytest.raises(ControlClientError, match="is the service running"):
        ControlClient(tmp_path / "none.sock").connect()


# -- review R3: socket creation, single instance, memory bounds, hostile names -------------------------------


def test_socket_is_owner_only_until_group_and_mode_are_applied(tmp_path: Path,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """Bound under umask 0177: even with a permissive process umask there is no instant where the socket is
    group/world accessible before chmod; and the process umask is restored afterwards."""
    seen: list[int] = []
    real_chmod = os.chmod

    def spy(path: Any, mode: int, *a: Any, **kw: Any) -> None:
        seen.append(stat.S_IMODE(os.stat(path).st_mode))
        real_chmod(path, mode, *a, **kw)

    monkeypatch.setattr(os, "chmod", spy)
    old = os.umask(0)
    try:
        s = ControlServer(tmp_path / "c.sock", handler, mode=0o660)
        s.start()
        try:
            assert os.umask(0) == 0  # restored to what the process had
            assert seen == [0o600]
            assert stat.S_IMODE(os.stat(s.path).st_mode) == 0o660
        finally:
            s.stop()
    finally:
        os.umask(old)


def test_second_server_refused_by_the_lock_naming_the_pid(tmp_path: Path) -> None:
    path = tmp_path / "c.sock"
    s = ControlServer(path, handler)
    s.start()
    try:
        other = ControlServer(path, handler)
        with pytest.raises(OSError, match=rf"already listening.*pid {os.getpid()}"):
            other.start()
        with ControlClient(path) as c:  # the first one is untouched
            assert c.call("echo", x=1) == {"echo": 1}
    finally:
        s.stop()
    again = ControlServer(path, handler)  # the lock is released on stop
    again.start()
    again.stop()


def test_leftover_lock_and_socket_of_a_crashed_service_are_taken_over(tmp_path: Path) -> None:
    path = tmp_path / "c.sock"
    stale = socket.socket(socket.AF_UNIX)
    stale.bind(str(path))
    stale.close()
    (tmp_path / "c.sock.lock").write_text("12345\n")  # nobody holds the flock: the holder died
    s = ControlServer(path, handler)
    s.start()
    try:
        with ControlClient(path) as c:
            assert c.call("echo", x=2) == {"echo": 2}
    finally:
        s.stop()


def big_handler(req: dict[str, Any]) -> dict[str, Any]:
    return {"blob": "y" * 100_000}


def test_client_that_never_reads_is_cut_off_and_others_are_served(tmp_path: Path) -> None:
    """Requests whose answers are never read must not grow the service's memory without bound."""
    s = ControlServer(tmp_path / "c.sock", big_handler)
    s.start()
    try:
        n = 40  # 40 x 100 kB answers = 4 MB > MAX_OUTBUF_BYTES + the kernel's socket buffers
        with socket.socket(socket.AF_UNIX) as hog:
            hog.connect(str(s.path))
            hog.sendall(b'{"cmd":"big"}\n' * n)
            # the hog reads nothing until the server has given up on it (a client that reads as fast as it
            # is answered is not one to cut off: waiting on the server's counter, not on time)
            wait_for(lambda: s.bad_requests >= 1, what="the server to cut off the client that does not read")
            buf = b""
            try:
                while chunk := hog.recv(65536):
                    buf += chunk
            except ConnectionResetError:
                pass
        assert buf.count(b"\n") < n  # cut off before all answers were produced
        assert s.bad_requests == 1
        with ControlClient(s.path) as c:
            assert len(c.call("big")["blob"]) == 100_000
    finally:
        s.stop()


def test_line_that_never_ends_does_not_block_other_clients(server: ControlServer) -> None:
    with socket.socket(socket.AF_UNIX) as slow:
        slow.connect(str(server.path))
        slow.sendall(b'{"cmd":"echo","x":')  # and never finishes the line
        with ControlClient(server.path) as c:
            assert c.call("echo", x="other") == {"echo": "other"}


def test_deeply_nested_json_is_an_error_not_a_crash(server: ControlServer) -> None:
    with ControlClient(server.path) as c:
        r = c.send_raw(b"[" * 60_000 + b"]" * 10)
        assert r["ok"] is False
        assert c.call("echo", x=1) == {"echo": 1}


def test_concurrent_clients_each_get_their_own_answers(server: ControlServer) -> None:
    import threading

    errors: list[str] = []

    def worker(k: int) -> None:
        try:
            with ControlClient(server.path) as c:
                for i in range(50):
                    got = c.call("echo", x=[k, i])
                    if got != {"echo": [k, i]}:
                        errors.append(f"{k},{i}: {got}")
        except Exception as exc:  # reported below, not lost in the thread
            errors.append(repr(exc))

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []


def test_every_command_but_the_status_is_logged_with_its_sender(server: ControlServer,
                                                                 caplog: pytest.LogCaptureFixture) -> None:
    """SO_PEERCRED of the connection names who sent it (issue 13: two users on one machine)."""
    import logging

    caplog.set_level(logging.INFO, logger="bighand_capture.control.socket_protocol")
    with ControlClient(server.path) as c:
        c.call("echo", x=1)
        c.send_raw(b'{"cmd":"status"}')  # (this handler does not know it: answered with an error, not logged)
    sent = [r.getMessage() for r in caplog.records if r.getMessage().startswith("control: ")]
    assert sent == [f"control: echo from pid {os.getpid()}, user {pwd.getpwuid(os.getuid()).pw_name} "
                    f"(uid {os.getuid()})"]
