"""``status``, ``record start|stop`` and ``mark``: talk to the running service over its control socket.

Each finds the service by ``--socket PATH``, else ``--config PATH`` (the socket named there), else
$BIGHAND_CAPTURE_SOCKET, else /run/bighand-capture/control.sock.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from bighand_capture.cli.errors import CliError, UsageError
from bighand_capture.service.config import ConfigError, socket_path_for
from bighand_capture.control.socket_protocol import ControlClient, ControlClientError
from bighand_capture.service.sessions import CAPTURE_MODES

# Only light modules above (no numpy, scipy, IK or pipeline): `mark` should reach the service in tens of
# ms after Enter, not after the service factory's imports (1.5-2 s measured before).

FIND_HELP = """\
The service is found by --socket PATH, else by --config PATH (its control.socket), else
$BIGHAND_CAPTURE_SOCKET, else /run/bighand-capture/control.sock. You need to be in the socket's group
(default `bighand`) to talk to it.
"""


def _add_target(p: argparse.ArgumentParser) -> None:
    p.add_argument("--socket", metavar="PATH", help="the service's control socket")
    p.add_argument("--config", metavar="PATH", help="a service config file; its control.socket is used")


def _client(args: argparse.Namespace) -> ControlClient:
    try:
        path = socket_path_for(args.socket, args.config)
    except ConfigError as exc:
        raise UsageError(str(exc)) from None
    try:
        return ControlClient(path).connect()
    except ControlClientError as exc:
        raise CliError(str(exc)) from None


def _call(args: argparse.Namespace, cmd: str, **kw: Any) -> dict[str, Any]:
    client = _client(args)
    try:
        return client.call(cmd, **kw)
    except ControlClientError as exc:
        code = f" ({exc.code})" if exc.code else ""
        if exc.code == "bad_request":  # the service refused the arguments (a subject name, a mark): bad usage
            raise UsageError(f"{exc}{code}") from None
        raise CliError(f"{exc}{code}") from None
    finally:
        client.close()


class _Watcher:
    """The status snapshots of a watch: reconnects whenever the service is not reachable (a restart, a
    service not started yet) and says since when, instead of ending the watch or freezing the last frame.
    """

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.client: ControlClient | None = None
        self.down_since: float | None = None  # time.time() of the first failed snapshot in a row
        self.error = ""

    def snapshot(self) -> dict[str, Any] | None:
        """The service's status, or None while it cannot be reached (``down_since``/``error`` say why)."""
        try:
            if self.client is None:
                self.client = _client(self.args)
            st = self.client.call("status")
        except (CliError, ControlClientError) as exc:
            if self.client is not None:
                self.client.close()
                self.client = None
            if self.down_since is None:
                self.down_since = time.time()
            self.error = str(exc)
            return None
        self.down_since = None
        return st

    def unreachable(self) -> dict[str, Any]:
        """What a watch shows while the service is away (JSON lines get it as an object too)."""
        since = self.down_since or time.time()
        return {"service": {"state": "unreachable", "since_utc": _utc_text(since),
                            "since_local": time.strftime("%H:%M:%S", time.localtime(since)),
                            "error": self.error, "retrying_every_s": self.args.interval}}

    def close(self) -> None:
        if self.client is not None:
            self.client.close()


def _utc_text(t: float) -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(t))


def _unreachable_text(down: dict[str, Any]) -> Any:
    from rich.text import Text

    svc = down["service"]
    return Text(f"service not reachable since {svc['since_local']} ({svc['error']}); retrying every "
                f"{svc['retrying_every_s']:g} s (Ctrl-C to leave)", style="bold red")


def cmd_status(args: argparse.Namespace) -> int:
    if args.interval <= 0:
        raise UsageError(f"--interval must be a positive number of seconds, got {args.interval:g}")
    if args.count is not None and args.count < 1:
        raise UsageError(f"--count must be at least 1, got {args.count}")
    if not args.watch:
        if args.count is not None:
            raise UsageError("--count goes with --watch")
        if args.json:
            print(json.dumps(_call(args, "status"), indent=2))
            return 0
        from rich.console import Console

        from bighand_capture.dashboard.view import render

        console = Console()
        console.print(render(_call(args, "status"), height=console.height if console.is_terminal else None))
        return 0
    return _watch(args)


def _watch(args: argparse.Namespace) -> int:
    """``status --watch``: a snapshot every ``--interval`` s until Ctrl-C (or ``--count`` snapshots).

    On a terminal the dashboard is redrawn in place; otherwise (a pipe, a file, a lab display's log)
    each snapshot is printed after the previous one, so nothing waits for a terminal. Exit code: 0 when
    the last snapshot reached the service, 1 when it did not.
    """
    from rich.console import Console
    from rich.live import Live

    from bighand_capture.dashboard.view import render

    watcher = _Watcher(args)
    console = Console()
    live: Live | None = None
    n = 0
    st: dict[str, Any] | None = None
    try:
        while True:
            st = watcher.snapshot()
            if args.json:
                print(json.dumps(st if st is not None else watcher.unreachable()), flush=True)
            else:
                height = console.height if console.is_terminal else None  # compact on a small terminal
                view = render(st, height) if st is not None else _unreachable_text(watcher.unreachable())
                if console.is_terminal:
                    if live is None:
                        live = Live(view, console=console, refresh_per_second=4, screen=False)
                        live.start()
                    else:
                        live.update(view)
                else:
                    console.print(view)
                    console.file.flush()
            n += 1
            if args.count is not None and n >= args.count:
                break
            time.sleep(args.interval)
    except KeyboardInterrupt:
        pass
    finally:
        if live is not None:
            live.stop()
        watcher.close()
    return 0 if st is not None else 1


def _record_usage(args: argparse.Namespace) -> int:
    raise UsageError("record: say `record start --subject ID` or `record stop`")


def cmd_record_start(args: argparse.Namespace) -> int:
    hand = None
    if args.hand is not None:
        from pathlib import Path

        from bighand_capture.cli.errors import require_file

        path = require_file(Path(args.hand), "--hand")
        try:
            hand = path.read_text(encoding="utf-8")  # sent as text: the service need not be able to read it
        except (OSError, UnicodeDecodeError) as exc:
            raise CliError(f"--hand {path}: cannot read: {exc}") from None
    r = _call(args, "record.start", subject=args.subject, session=args.session, mode=args.mode, hand=hand,
              **({"force": True} if args.force else {}))
    print(f"recording {r['subject']}/{r['session']} ({r['mode']}) into {r['directory']}"
          + (f"; hand model of subject {r['hand_subject']}" if r.get("hand_subject") else ""))
    for w in r.get("warnings") or []:
        print(f"warning: {w}", file=sys.stderr)
    return 0


def cmd_record_stop(args: argparse.Namespace) -> int:
    r = _call(args, "record.stop")
    files = r.get("files") or []
    print(f"stopped {r.get('subject')}/{r.get('session')} after {r.get('duration_s', 0):.1f} s; "
          f"{len(files)} file(s): {', '.join(files) or '-'}")
    return 0


def cmd_mark(args: argparse.Namespace) -> int:
    from bighand_capture.cli.main import KEY_PRESS

    # stamped with this command's start (the Enter key), not with when the request arrives
    r = _call(args, "mark", text=" ".join(args.text), at_ns=KEY_PRESS["monotonic_ns"])
    wall = KEY_PRESS["wall_s"]
    stamp = time.strftime("%H:%M:%S", time.localtime(wall)) + f".{int(wall * 1000) % 1000:03d}"
    into = r.get("into_recording_s")
    where = f" ({into:.1f} s into {r.get('session')})" if into is not None else ""
    print(f"marked at {stamp}{where}: {r['text']}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``status``, ``record`` and ``mark``."""
    p = subparsers.add_parser(
        "status", help="the running service's status (devices, sensors, timing, sync, IK, recording)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Show the service's status once, or as a live dashboard with --watch.\n\n"
                    "Red/amber cells follow the lab thresholds (rate below 98%/90% of expected, sensor not\n"
                    "attached or saturated, gap p99 above 695 us (half the record period), fewer than 99%/90% frames paired, IK valid\n"
                    "below 95%/80%, disk full within 30/5 minutes, any writer overflow).\n\n" + FIND_HELP,
        epilog="examples:\n  bighand-capture status --watch\n  bighand-capture status --json | jq .sync\n"
               "  bighand-capture status --config fixtures/demo/config.toml",
    )
    _add_target(p)
    p.add_argument("--watch", action="store_true", help="refresh continuously (Ctrl-C to leave); keeps retrying "
                                                         "while the service is not reachable (a restart)")
    p.add_argument("--json", action="store_true", help="print the raw status as JSON (one object per line "
                                                        "with --watch)")
    p.add_argument("--interval", type=float, default=1.0, metavar="S",
                   help="refresh period, > 0 (default 1 s); also the retry period while the service is away")
    p.add_argument("--count", type=int, metavar="N", help="with --watch: stop after N snapshots (for scripts)")
    p.set_defaults(func=cmd_status)

    r = subparsers.add_parser(
        "record", help="start or stop recording a session",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Start or stop a recording. Files go to <recording.directory>/<subject>/<session>/.\n"
                    "Names: 1-64 letters, digits, '_', '-', '.'. Modes follow the paper's protocol:\n"
                    "schemed (extremal-pose transitions), random (free exploration), egocentric.\n\n" + FIND_HELP,
        epilog="examples:\n  bighand-capture record start --subject s01 --session day1-a --mode schemed\n"
               "  bighand-capture record stop",
    )
    rs = r.add_subparsers(dest="record_command", metavar="start|stop")
    r.set_defaults(func=_record_usage)
    st = rs.add_parser("start", help="start recording", formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Start recording a session. While the clock models warm up (after the\n"
                                   "service starts or a device is replugged) the start is refused with how\n"
                                   "long to wait; --force records anyway, every frame flagged timing_unlocked.\n\n"
                                   + FIND_HELP)
    _add_target(st)
    st.add_argument("--subject", required=True, help="subject id, e.g. s01")
    st.add_argument("--session", help="session name (default: the local date and time)")
    st.add_argument("--mode", choices=CAPTURE_MODES, default="schemed", help="capture protocol (default schemed)")
    st.add_argument("--force", action="store_true",
                    help="start even while a clock model warms up (its frames are annotated timing_unlocked)")
    st.add_argument("--hand", metavar="FILE", help="the subject's hand-shape file (bighand-capture hand make), used "
                                                   "from this recording on instead of the configured one")
    st.set_defaults(func=cmd_record_start)
    sp = rs.add_parser("stop", help="stop recording (the file is finished and indexed)",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Stop the current recording.\n\n" + FIND_HELP)
    _add_target(sp)
    sp.set_defaults(func=cmd_record_stop)

    m = subparsers.add_parser(
        "mark", help="put a marker into the current recording",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Write a session marker (text at the current capture time) into the recording,\n"
                    "e.g. when a sensor slipped or the subject changed pose set.\n\n" + FIND_HELP,
        epilog='example:\n  bighand-capture mark "index sensor re-taped"',
    )
    _add_target(m)
    m.add_argument("text", nargs="+", help="marker text")
    m.set_defaults(func=cmd_mark)

