"""Top functions per thread from a py-spy sampling profile (``py-spy record -f raw --threads``).

Reads the collapsed stacks py-spy writes (one line per distinct stack: ``thread (tid): name;frame;...;leaf
count``) and prints one JSON object: per thread, its share of all on-CPU samples and its top functions by
self samples (the leaf frame) and by inclusive samples (any frame of the stack), as shares of that
thread's samples. Samples whose leaf is a wait (``IDLE_LEAVES``) are counted apart (``waiting_samples``),
not as work. What the issue-18 profile summaries in bench/results are made of::

    py-spy record -p PID -d 60 -r 50 --nonblocking --threads -f raw -o /tmp/stacks.txt
    python bench/profile_summary.py /tmp/stacks.txt --label "service, live pace, recording" > bench/results/profile-service.json

Why by hand: py-spy's own ``top`` view is interactive and its speedscope/flamegraph outputs are for
viewers; no library summarises collapsed stacks per thread.
"""

from __future__ import annotations

import argparse
import json
import re
from collections import Counter, defaultdict
from pathlib import Path

LINE = re.compile(r"^thread \((?P<tid>\w+)\): (?P<name>[^;]*);(?P<stack>.*) (?P<count>\d+)$")
FRAME = re.compile(r"^(?P<func>.*?) \((?P<file>[^:()]+)(?::\d+)?\)$")
# leaves where a thread waits, not works: py-spy's idle detection misses them with --nonblocking
IDLE_LEAVES = ("Condition.wait (threading.py)", "Event.wait (threading.py)", "EpollSelector.select (selectors.py)",
               "select (selectors.py)", "Thread.join (threading.py)")


def function_of(frame: str) -> str:
    """``Class.method (path/file.py:123)`` -> ``Class.method (path/file.py)``: lines of one function merged."""
    m = FRAME.match(frame)
    return f"{m['func']} ({m['file']})" if m else frame


def summarise(path: Path, top: int) -> dict:
    self_by: dict[str, Counter] = defaultdict(Counter)
    incl_by: dict[str, Counter] = defaultdict(Counter)
    total: Counter = Counter()
    idle: Counter = Counter()
    bad = 0
    for line in path.read_text().splitlines():
        m = LINE.match(line.strip())
        if m is None:
            bad += 1
            continue
        thread, count = m["name"] or f"tid {m['tid']}", int(m["count"])
        frames = [function_of(f) for f in m["stack"].split(";") if f]
        if not frames:
            continue
        if frames[-1] in IDLE_LEAVES:
            idle[thread] += count
            continue
        total[thread] += count
        self_by[thread][frames[-1]] += count
        for f in set(frames):
            incl_by[thread][f] += count
    all_samples = sum(total.values())
    threads = {}
    for thread, n in total.most_common():
        threads[thread] = {
            "share_of_samples": round(n / all_samples, 4),
            "samples": n,
            "waiting_samples": idle[thread],
            "top_self": [[f, round(c / n, 4)] for f, c in self_by[thread].most_common(top)],
            "top_inclusive": [[f, round(c / n, 4)] for f, c in incl_by[thread].most_common(top)
                              if not f.startswith(("Thread.", "<module>"))][:top],
        }
    return {"samples": all_samples, "unparsed_lines": bad, "threads": threads}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("stacks", type=Path, help="py-spy raw (collapsed) output")
    ap.add_argument("--top", type=int, default=12, help="functions per thread and list")
    ap.add_argument("--label", default="", help="what was profiled (kept in the JSON)")
    args = ap.parse_args()
    out = summarise(args.stacks, args.top)
    out["label"] = args.label
    print(json.dumps(out))


if __name__ == "__main__":
    main()
