"""Ends a local Ray cluster's processes when the driver that started it dies without ending them.

A driver killed outright (SIGKILL, the OOM killer) takes Ray's raylet and GCS server with it,
but not the agents the raylet starts (DashboardAgent, RuntimeEnvAgent): they see the raylet
gone within a second and then wait a minute on a report to the dead GCS before they exit. So
the driver starts this watcher beside its cluster (orchestrator.engine.cluster): it notes the
driver's descendants every POLL_S, and once the driver is dead it sends each one still alive
(the same process: its start time is checked) SIGTERM, and SIGKILL to any left GRACE_S later.
The driver ends the watcher once it shut its cluster down itself. Linux (/proc) only;
elsewhere it returns at once.
"""

from __future__ import annotations

import os
import signal
import socket
import time
from collections import defaultdict
from pathlib import Path

from orchestrator.engine.driver import proc_stat, process_alive

POLL_S = 0.5
GRACE_S = 2.0


def descendants(pid: int) -> dict[int, str]:
    """pid -> start time (clock ticks) of every descendant of `pid` now."""
    children: dict[int, list[int]] = defaultdict(list)
    starts: dict[int, str] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue  # ended meanwhile
        children[int(fields[1])].append(int(entry.name))
        starts[int(entry.name)] = fields[19]
    out: dict[int, str] = {}
    todo = list(children[pid])
    while todo:
        p = todo.pop()
        if p not in out and p in starts:
            out[p] = starts[p]
            todo += children[p]
    return out


def alive(pid: int, start: str) -> bool:
    """Whether the process `pid` that started at `start` lives (a zombie does not)."""
    stat = proc_stat(pid)
    return stat is not None and stat[0] != "Z" and stat[1] == start


def _signal(procs: dict[int, str], sig: int) -> None:
    for pid, start in procs.items():
        if alive(pid, start):
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass


def watch(pid: int, started: str) -> None:
    """Until the driver `pid` (started at `started`) dies, then ends what it left running."""
    if not Path("/proc/self/stat").exists():
        return
    host, seen = socket.gethostname(), {}
    while process_alive(host, pid, started):
        seen |= descendants(pid)
        time.sleep(POLL_S)
    seen.pop(os.getpid(), None)
    _signal(seen, signal.SIGTERM)
    end = time.monotonic() + GRACE_S
    while time.monotonic() < end and any(alive(p, s) for p, s in seen.items()):
        time.sleep(0.1)
    _signal(seen, signal.SIGKILL)
