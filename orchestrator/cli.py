"""`python -m orchestrator <command>`: sweep, expand, ui, plan, search, optuna-ui.

Exit codes: 0 done; 1 some trials failed (rerun to retry them); 2 bad input (one line on stderr:
where, key, fix; nothing written, nothing started); 130 interrupted.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from orchestrator import plan
from orchestrator.cluster import COHORTS_PER_GPU
from orchestrator.driver import sigterm_as_interrupt
from orchestrator.errors import BadInput
from orchestrator.search import add_search_commands
from orchestrator.search.storage import redact
from orchestrator.sweep import SweepOptions, run_sweep
from orchestrator.sweepfile import load_sweep
from orchestrator.tracking import (
    DEFAULT_URI,
    artifact_root,
    check_uri,
    is_server,
    resolve_uri,
    view_url,
    viewed_experiment,
)

DEFAULT_PORT = 5000


class _Parser(argparse.ArgumentParser):
    """argparse, but a bad flag is one line and exit code 2, like every other bad input."""

    def error(self, message: str) -> None:
        sys.stderr.write(f"error: {self.prog}: {message}\n")
        raise SystemExit(2)


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer >= 1")
    return value


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m orchestrator", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    uri_help = "MLflow tracking URI (default: $MLFLOW_TRACKING_URI, else sqlite:///mlflow.db)"

    s = sub.add_parser("sweep", help="run a sweep file (resumes: finished trials are skipped)")
    s.add_argument("sweep", type=Path, help="a YAML file under sweeps/")
    s.add_argument("--tracking-uri", help=uri_help)
    s.add_argument(
        "--cohort-size", type=positive_int, help="trials per cohort task (default: device capacity)"
    )
    s.add_argument("--max-in-flight", type=positive_int, help="cohort tasks submitted at once")
    s.add_argument(
        "--num-cpus", type=positive_int, help="CPUs of a local Ray cluster (default: all)"
    )
    s.add_argument("--reports-dir", type=Path, default=Path("reports"), help="default: reports/")
    s.add_argument(
        "--cohorts-per-gpu",
        type=positive_int,
        default=COHORTS_PER_GPU,
        help=f"cohort tasks sharing each GPU (default: {COHORTS_PER_GPU})",
    )

    e = sub.add_parser("expand", help="validate a sweep file and list its trials (writes nothing)")
    e.add_argument("sweep", type=Path)

    u = sub.add_parser(
        "ui", help="serve the MLflow dashboard on 127.0.0.1 and print the address of a sweep's runs"
    )
    u.add_argument("--tracking-uri", help=uri_help)
    u.add_argument("--port", type=positive_int, default=DEFAULT_PORT)
    u.add_argument(
        "--experiment", help="the sweep or study to open (default: the one that ran last)"
    )

    pl = sub.add_parser("plan", help="recommend an allocation for a real budget")
    pl.add_argument("--N", type=positive_int, required=True, help="the real demonstration budget")
    pl.add_argument(
        "--from",
        dest="source",
        type=Path,
        help="a finished sweep (its reports/) or a results .jsonl",
    )
    pl.add_argument("--reports-dir", type=Path, default=Path("reports"), help="default: reports/")
    pl.add_argument(
        "--regime",
        help="plan from the trials of this regime (a label of the report's regime map)",
    )

    add_search_commands(sub)
    return p


def _cmd_expand(args) -> int:
    sweep = load_sweep(args.sweep)
    for t in sweep.trials:
        cell = ", ".join(f"{k}={v}" for k, v in t.cell.items())
        print(f"{t.spec.trial_id}  seed={t.spec.seed}  {cell}")
    print(f"{sweep.name}: {len(sweep.trials)} trials, base {sweep.base}", file=sys.stderr)
    return 0


def _print_summary(summary, uri: str) -> None:
    """The report's Markdown as it is (its tables read well as plain text), then where to look."""
    print(summary.report.markdown)
    ran = f"{summary.ran} run now, {len(summary.failures)} failed"
    print(f"{summary.name}: {summary.total} trials, {ran}, {summary.wall_s:.0f} s")
    for f in summary.failures[:5]:
        print(f"  failed {f.trial_id}: {f.error}")
    print(f"Report: {summary.report.folder / 'summary.md'}")
    if is_server(uri):
        print(f"Dashboard: {view_url(uri, summary.experiment_id)}")
        return
    if uri == DEFAULT_URI:
        command = f"make ui EXPERIMENT={summary.name}"
    else:
        ui = f"python -m orchestrator ui --tracking-uri '{redact(uri)}'"
        command = f"{ui} --experiment {summary.name}"
    url = view_url(f"http://127.0.0.1:{DEFAULT_PORT}", summary.experiment_id)
    print(f"Dashboard: {command}, then {url}")


def _cmd_sweep(args) -> int:
    """An interrupt, Ctrl-C or SIGTERM, releases the claims and ends the run KILLED."""
    sweep = load_sweep(args.sweep)  # first: a bad file stops here, before any store or Ray
    uri = resolve_uri(args.tracking_uri)
    check_uri(uri)
    opts = SweepOptions(
        uri, args.cohort_size, args.max_in_flight, args.num_cpus, args.reports_dir,
        args.cohorts_per_gpu,
    )  # fmt: skip
    with sigterm_as_interrupt():
        summary = run_sweep(sweep, opts)
    _print_summary(summary, uri)
    return 1 if summary.failures else 0


def _cmd_ui(args) -> int:
    """Prints the address of the experiment in its view (its runs with the study's columns),
    then serves the store (replaces this process); a server's store is served already."""
    uri = resolve_uri(args.tracking_uri)
    check_uri(uri)
    base = uri.rstrip("/") if is_server(uri) else f"http://127.0.0.1:{args.port}"
    found = viewed_experiment(uri, args.experiment)
    where = base if found is None else view_url(base, found.experiment_id)
    named = "" if found is None else f"experiment '{found.name}', "
    if is_server(uri):
        print(f"MLflow dashboard: {where}  ({named}already served)")
        return 0
    print(f"MLflow dashboard: {where}  ({named}store {redact(uri)}; Ctrl-C stops it)", flush=True)
    mlflow = str(Path(sys.executable).with_name("mlflow"))
    root = artifact_root(uri)
    cmd = [mlflow, "ui", "--backend-store-uri", uri, "--default-artifact-root", root.as_uri()]
    cmd += ["--artifacts-destination", str(root)]
    os.execv(mlflow, [*cmd, "--host", "127.0.0.1", "--port", str(args.port)])


def _cmd_plan(args) -> int:
    try:
        source = str(args.source) if args.source else None
        print(plan.main(args.N, source, args.reports_dir, args.regime))
    except ValueError as e:
        raise BadInput("plan", "", str(e)) from None
    return 0


COMMANDS = {"sweep": _cmd_sweep, "expand": _cmd_expand, "ui": _cmd_ui, "plan": _cmd_plan}


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        handler = COMMANDS.get(args.command) or args.func
        return handler(args)
    except BadInput as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: rerun the same command to resume", file=sys.stderr)
        return 130
