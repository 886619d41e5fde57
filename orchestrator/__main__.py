"""`python -m orchestrator`: the command line (orchestrator.cli), ended without the interpreter's
teardown once the command's work is settled."""

import atexit
import os
import sys

_exit_code = [1]
"""What the process exits with: main()'s code, or SystemExit's; 1 if anything else ended it."""


def _end_now() -> None:
    # Registered before anything else, so it runs after every other exit handler. By then the
    # store is settled and every file the command wrote is closed; the interpreter's teardown
    # of its modules and native extensions (Ray's, gRPC's) would add about 2 s to every exit,
    # a stop's included (bench/README.md), and keep nothing a user needs.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(_exit_code[0])


atexit.register(_end_now)

from orchestrator.cli import main  # noqa: E402 - after the handler, so it runs last

try:
    _exit_code[0] = main()
except SystemExit as e:  # argparse's --help and bad flags end this way
    _exit_code[0] = e.code if isinstance(e.code, int) else int(e.code is not None)
    raise
raise SystemExit(_exit_code[0])
