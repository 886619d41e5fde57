"""`python -m orchestrator`: the command line (orchestrator.cli), ended without the interpreter's
teardown once the command's work is settled."""

import atexit
import os
import sys

from orchestrator.cli import main

code = main()
# By now the store is settled and every file the command wrote is closed. What a normal exit
# would still do, tearing down Ray's and gRPC's native state, takes about 2 s on every exit, a
# stop's included (bench/README.md), and keeps nothing a user needs; the exit handlers still run.
atexit._run_exitfuncs()
sys.stdout.flush()
sys.stderr.flush()
os._exit(code)
