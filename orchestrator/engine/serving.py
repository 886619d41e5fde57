"""Serving a dashboard (MLflow's, optuna-dashboard) on 127.0.0.1: its address is printed once it
answers, not when it is started, since on a busy machine the server takes minutes to come up
and an address that does not answer yet reads as a broken one."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Mapping, Sequence

from orchestrator.engine.errors import BadInput

POLL_S = 0.5


def check_port_free(port: int) -> None:
    """A BadInput when something listens on 127.0.0.1:port already: it, not the server started
    here, would answer the polls (and the started server would exit)."""
    with socket.socket() as s:
        s.settimeout(1.0)
        if s.connect_ex(("127.0.0.1", port)) == 0:
            raise BadInput(
                "--port", "", f"port {port} on 127.0.0.1 is in use",
                f"pass --port {port + 1} (PORT={port + 1} for make), or stop what serves it",
            )  # fmt: skip


def answers(url: str) -> bool:
    """Whether an HTTP server answers at `url` (any status: an error page is an answer)."""
    try:
        urllib.request.urlopen(url, timeout=2).close()
    except urllib.error.HTTPError:
        return True
    except OSError:
        return False
    return True


def serve(cmd: Sequence[str], port: int, ready: str, env: Mapping[str, str] | None = None) -> int:
    """Runs the server `cmd` listening on 127.0.0.1:port, with `env` added to this process's
    environment, until it exits, printing `ready` once it answers; the server's exit code, or
    130 once a stop (Ctrl-C, SIGTERM) ended it."""
    check_port_free(port)
    print(f"starting the server on 127.0.0.1:{port} ...", file=sys.stderr, flush=True)
    proc = subprocess.Popen(list(cmd), env={**os.environ, **(env or {})})
    stopped = []

    def stop(*_) -> None:
        stopped.append(True)
        proc.terminate()

    # Ctrl-C reaches the server too (one process group); SIGTERM, a scheduler's, only this one.
    previous = signal.signal(signal.SIGTERM, stop)
    try:
        while proc.poll() is None and not answers(f"http://127.0.0.1:{port}/"):
            time.sleep(POLL_S)
        if proc.poll() is None:
            print(ready, flush=True)
        code = proc.wait()
    except KeyboardInterrupt:
        stop()
        code = proc.wait()
    finally:
        signal.signal(signal.SIGTERM, previous)
    return 130 if stopped else code
