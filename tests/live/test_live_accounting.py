"""What the live view counts about slow clients (bighand_capture/live/accounting.py).

foxglove-sdk drops a slow client's oldest messages without counting them; its only signal is a log line
("outbox for client <address> full", throttled to one per 30 s per process). The report test runs in a
fresh process, so the SDK's throttle is fresh: its first report is the one counted.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from collections import Counter
from pathlib import Path

import pytest

from bighand_capture.live.accounting import ClientLedger

ROOT = Path(__file__).resolve().parents[2]

STALLED = textwrap.dedent("""
    import json, sys
    sys.path.insert(0, sys.argv[1])
    import foxglove
    from bighand_capture.live.accounting import SdkOutboxReports
    from tests.live.fgclient import FoxgloveClient
    reports = SdkOutboxReports()
    reports.install(foxglove)
    ctx = foxglove.Context()
    ch = foxglove.Channel("/x", schema=foxglove.Schema(name="x", encoding="protobuf", data=b""),
                          message_encoding="protobuf", context=ctx)
    server = foxglove.start_server(host="127.0.0.1", port=0, context=ctx, message_backlog_size=4)
    client = FoxgloveClient(f"ws://127.0.0.1:{server.port}", max_queue=1)  # reads nothing from here on
    client.wait_channels({"/x"})
    client.subscribe(["/x"])
    while not ch.has_sinks():  # the server has taken the subscription
        pass
    payload, sent = bytes(600_000), 0
    while not reports.by_client and sent < 20_000:  # ~12 GB at most: far past socket buffers + backlog
        ch.log(payload, log_time=sent)
        sent += 1
    host, port = client.ws.local_address[:2]
    print(json.dumps({"reports": dict(reports.by_client), "client": f"{host}:{port}", "sent": sent}))
    reports.remove()
    client.close()
    server.stop()
""")


def test_the_sdks_slow_client_report_is_counted_for_that_client() -> None:
    pytest.importorskip("foxglove", reason="the live extra (foxglove-sdk) is not installed")
    pytest.importorskip("websockets", reason="websockets (dev extra) is not installed")
    out = subprocess.run([sys.executable, "-c", STALLED, str(ROOT)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["reports"] == {got["client"]: 1}, got  # one episode reported (throttled), for that client


def test_ledger_counts_what_was_offered_to_each_client_while_subscribed() -> None:
    published: Counter[str] = Counter()
    ledger = ClientLedger(lambda t: published[t])
    published["/a"] = 10  # before anyone subscribed: offered to nobody
    ledger.subscribe(1, "/a")
    ledger.subscribe(1, "/b")
    published["/a"] += 5
    published["/b"] += 2
    ledger.subscribe(2, "/a")
    published["/a"] += 1
    assert ledger.snapshot() == {"1": {"topics": ["/a", "/b"], "offered": 8}, "2": {"topics": ["/a"], "offered": 1}}
    ledger.unsubscribe(1, "/a")  # what /a offered client 1 stays in its count; /a grows for client 2 only
    published["/a"] += 4
    published["/b"] += 1
    assert ledger.snapshot() == {"1": {"topics": ["/b"], "offered": 9}, "2": {"topics": ["/a"], "offered": 5}}
    ledger.unsubscribe(1, "/b")  # its last channel: the client is gone
    ledger.unsubscribe(1, "/b")  # a repeated unsubscribe changes nothing
    assert ledger.snapshot() == {"2": {"topics": ["/a"], "offered": 5}} and ledger.clients_gone == 1
