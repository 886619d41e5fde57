"""`anchorsweep <command>`: sweep, study, expand, report, ui, plan, archive, search, optuna-ui.

The same as `python -m orchestrator <command>`; `anchorsweep` is installed with the package.

Exit codes: 0 done; 1 some trials failed (rerun to retry them); 2 bad input (one line on stderr:
where, key, fix; nothing written, nothing started); 3 a fault of the store during the run (one
line: the fault and what was kept; the traceback in a log file, or on stderr with --debug); 130
interrupted.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import logging
import sys
import traceback
from collections import Counter
from pathlib import Path

from orchestrator.engine import plan
from orchestrator.engine.archive import LIMIT_BYTES, restore_archive, write_archive
from orchestrator.engine.cluster import COHORTS_PER_GPU, add_address_flag, check_ray_address
from orchestrator.engine.driver import orderly_stop
from orchestrator.engine.errors import BadInput
from orchestrator.engine.faults import StoreFault, add_debug_flag, write_log
from orchestrator.engine.preflight import add_reports_dir, preflight
from orchestrator.engine.redaction import redact
from orchestrator.engine.serving import serve
from orchestrator.engine.sweep import SweepOptions, run_sweep, stored_report
from orchestrator.engine.sweepfile import load_sweep, parse_sets
from orchestrator.engine.tracking import (
    DEFAULT_URI,
    artifact_root,
    check_uri,
    is_server,
    resolve_uri,
    view_url,
    viewed_experiment,
)
from orchestrator.search import add_search_commands
from orchestrator.study.file import load_study
from orchestrator.study.run import run_study
from workers.cohort import cohort_capacity
from workers.cost import logs_model
from workers.spec import TrialSpec

DEFAULT_PORT = 5000
FAULT_EXIT = 3
UI_URI_ENV = "MLFLOW_BACKEND_STORE_URI"
"""Where `mlflow ui` reads --backend-store-uri from when the flag is not given."""
"""The exit code of a run that a fault of its store ended."""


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


MAX_COHORT = max(
    cohort_capacity(kind, device) for kind in ("sim", "surrogate") for device in ("cuda", "cpu")
)
"""The largest --cohort-size: the most trials a cohort task holds on any device."""


def cohort_size(text: str) -> int:
    value = positive_int(text)
    if value > MAX_COHORT:
        raise argparse.ArgumentTypeError(
            f"{text!r} is over the most trials a cohort task holds, {MAX_COHORT}; use at most "
            f"{MAX_COHORT}, or leave it out for the device's capacity"
        )
    return value


def _store_flags(p: argparse.ArgumentParser, uri_help: str) -> None:
    """The flags of a command that reads a store and writes reports."""
    p.add_argument("--tracking-uri", help=uri_help)
    add_reports_dir(p)


def _set_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="lay a spec field over the file's 'set' (repeatable), e.g. train.stage1_epochs=50: "
        "validated and entering trial ids as the file's values do; a key the file sweeps is "
        "refused",
    )


def _run_flags(p: argparse.ArgumentParser, uri_help: str) -> None:
    """The flags of a command that runs sweeps."""
    _store_flags(p, uri_help)
    _set_flag(p)
    p.add_argument(
        "--dry-run", action="store_true", help="list the trials, each once; write nothing"
    )
    p.add_argument(
        "--cohort-size",
        type=cohort_size,
        help=f"trials per cohort task, at most {MAX_COHORT} (default: device capacity)",
    )
    p.add_argument(
        "--cohort-seconds",
        type=positive_int,
        help="the cost model's target for one cohort, in seconds (default: 90 on a GPU, 900 on "
        "a CPU): a cohort logs its trials when it ends, so this bounds what a stop or a job's "
        "time limit loses",
    )
    p.add_argument("--max-in-flight", type=positive_int, help="cohort tasks submitted at once")
    p.add_argument(
        "--resume-from",
        type=Path,
        help="an archive (anchorsweep archive) to restore into --tracking-uri's SQLite file "
        "first, which must not exist: resumes on this machine what a job cut elsewhere left",
    )
    p.add_argument(
        "--num-cpus", type=positive_int, help="CPUs of a local Ray cluster (default: all)"
    )
    p.add_argument(
        "--cohorts-per-gpu",
        type=positive_int,
        default=COHORTS_PER_GPU,
        help=f"cohort tasks sharing each GPU (default: {COHORTS_PER_GPU})",
    )
    add_address_flag(p)
    add_debug_flag(p)


def _json_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--json", action="store_true", help="print one JSON document on stdout instead of text"
    )


def _print_json(document: object) -> None:
    # default=float: report rows carry numpy scalars, which json cannot write by itself.
    print(json.dumps(document, indent=2, default=float))


def _version() -> str:
    try:
        return importlib.metadata.version("anchorsweep")
    except importlib.metadata.PackageNotFoundError:  # a checkout on sys.path, not installed
        return "unknown (not installed)"


def _parser() -> argparse.ArgumentParser:
    # Usage lines name the command as it was typed: the installed script or the module.
    prog = "anchorsweep" if Path(sys.argv[0]).name == "anchorsweep" else "python -m orchestrator"
    p = _Parser(prog=prog, description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    uri_help = "MLflow tracking URI (default: $MLFLOW_TRACKING_URI, else sqlite:///mlflow.db)"

    s = sub.add_parser("sweep", help="run a sweep file (resumes: finished trials are skipped)")
    s.add_argument("sweep", type=Path, help="a YAML file under sweeps/")
    _run_flags(s, uri_help)

    st = sub.add_parser(
        "study", help="run a study file's sweeps, then its index beside the paper (resumes)"
    )
    st.add_argument("study", type=Path, help="a YAML file under studies/")
    _run_flags(st, uri_help)

    e = sub.add_parser("expand", help="validate a sweep file and list its trials (writes nothing)")
    e.add_argument("sweep", type=Path)
    _json_flag(e)

    r = sub.add_parser(
        "report",
        help="write a sweep's report from the trials its store holds finished (runs nothing)",
    )
    r.add_argument("sweep", type=Path, help="the sweep file it ran from")
    _store_flags(r, uri_help)
    _set_flag(r)
    _json_flag(r)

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
        help="a finished sweep (its reports/) or a results .jsonl (default: the sweep "
        "report under --reports-dir written last)",
    )
    add_reports_dir(pl)
    pl.add_argument(
        "--regime",
        help="plan from the trials of this regime (a label of the report's regime map)",
    )
    _json_flag(pl)

    a = sub.add_parser(
        "archive",
        help="write a SQLite store as one file that sweep or study --resume-from restores on "
        "another machine",
    )
    a.add_argument("out", type=Path, help="the archive to write (.tar.gz)")
    a.add_argument("--tracking-uri", help=uri_help)

    add_search_commands(sub)
    return p


def _cell_text(cell) -> str:
    return ", ".join(f"{k}={v}" for k, v in cell.items())


def _print_trials(sweep, as_json: bool = False) -> None:
    """The sweep's trials on stdout (text, or one JSON document), their count on stderr."""
    if as_json:
        trials = [
            {
                "trial_id": t.spec.trial_id,
                "seed": t.spec.seed,
                "cell": dict(t.cell),
                "spec": t.spec.model_dump(mode="json"),
            }
            for t in sweep.trials
        ]
        _print_json({"name": sweep.name, "base": sweep.base, "set": sweep.sets, "trials": trials})
    else:
        for t in sweep.trials:
            print(f"{t.spec.trial_id}  seed={t.spec.seed}  {_cell_text(t.cell)}")
    print(f"{sweep.name}: {len(sweep.trials)} trials, base {sweep.base}", file=sys.stderr)


def _cmd_expand(args) -> int:
    _print_trials(load_sweep(args.sweep), args.json)
    return 0


def _dashboard(uri: str, experiment: str, experiment_id: str | None = None) -> str:
    """The last line of a run: how to open the store it used, on the experiment's view."""
    base = uri if is_server(uri) else f"http://127.0.0.1:{DEFAULT_PORT}"
    url = base if experiment_id is None else view_url(base, experiment_id)
    if is_server(uri):
        return f"Dashboard: {url}"
    if uri == DEFAULT_URI:
        command = f"make ui EXPERIMENT={experiment}"
    else:
        ui = f"anchorsweep ui --tracking-uri '{redact(uri)}'"
        command = f"{ui} --experiment {experiment}"
    return f"Dashboard: {command}, then {url}"


def _print_summary(summary, uri: str) -> None:
    """The report's Markdown as it is (its tables read well as plain text), then where to look."""
    print(summary.report.markdown)
    ran = f"{summary.ran} run now, {len(summary.failures)} failed"
    print(f"{summary.name}: {summary.total} trials, {ran}, {summary.wall_s:.0f} s")
    for f in summary.failures[:5]:
        print(f"  failed {f.trial_id}: {f.error}")
    print(f"Report: {summary.report.folder / 'summary.md'}")
    print(_dashboard(uri, summary.name, summary.experiment_id))


def _checked_uri(args, reports: list[str], specs: list[TrialSpec]) -> str:
    """The store's URI, once it and the reports folders (`reports`, by name, under
    --reports-dir) passed the preflight for the trials `specs`."""
    uri = resolve_uri(args.tracking_uri)
    check_uri(uri)
    models = sum(map(logs_model, specs))
    preflight(uri, [args.reports_dir / name for name in reports], len(specs), models)
    return uri


def _options(args, reports: list[str], specs: list[TrialSpec]) -> SweepOptions:
    """The run's options, once its store (restored from --resume-from first) and its reports
    folders passed the preflight and its Ray cluster, if it joins one, answers."""
    if args.resume_from:
        restored = restore_archive(args.resume_from, resolve_uri(args.tracking_uri))
        print(
            f"restored {args.resume_from.name}: {restored['artifacts']} artifacts", file=sys.stderr
        )
    uri = _checked_uri(args, reports, specs)
    return SweepOptions(
        uri, args.cohort_size, args.max_in_flight, args.num_cpus, args.reports_dir,
        args.cohorts_per_gpu, cohort_seconds=args.cohort_seconds,
        ray_address=check_ray_address(args.address),
    )  # fmt: skip


def _cmd_report(args) -> int:
    """An interrupted or running sweep's report so far, without starting Ray or a run."""
    sweep = load_sweep(args.sweep, parse_sets(args.set))
    uri = _checked_uri(args, [sweep.name], sweep.specs)
    report = stored_report(sweep, uri, args.reports_dir)
    summary = report.folder / "summary.md"
    if args.json:
        _print_json({
            "sweep": sweep.name, "report": str(summary), "finished": len(report.records),
            "missing": len(sweep.trials) - len(report.records), "kstar": report.kstar_rows,
            "regimes": report.regime_rows, "trials": report.records,
        })  # fmt: skip
        return 0
    print(report.markdown)
    print(f"Report: {summary}")
    return 0


def _cmd_sweep(args) -> int:
    """An interrupt, Ctrl-C or SIGTERM, releases the claims and ends the run KILLED."""
    # First: a bad file or --set stops here, before any store or Ray.
    sweep = load_sweep(args.sweep, parse_sets(args.set))
    if args.dry_run:
        _print_trials(sweep)
        return 0
    opts = _options(args, [sweep.name], sweep.specs)
    with orderly_stop():
        summary = run_sweep(sweep, opts)
    _print_summary(summary, opts.tracking_uri)
    return 1 if summary.failures else 0


def _print_study_trials(study) -> None:
    """Every distinct trial on stdout, with the sweep that runs it and those that reuse it; the
    counts per sweep and in all on stderr."""
    trials = study.trials()
    for tid, t in trials.items():
        first, *later = t.sweeps
        reused = f"  reused by {', '.join(later)}" if later else ""
        print(f"{tid}  {first}  seed={t.trial.spec.seed}  {_cell_text(t.trial.cell)}{reused}")
    for experiment, sweep in study.sweeps:
        here = sum(trials[s.trial_id].sweeps[0] == sweep.name for s in sweep.specs)
        kinds = "/".join(sorted({s.kind for s in sweep.specs}))
        print(
            f"  {experiment}: {sweep.name} ({sweep.path}), {len(sweep.trials)} {kinds} trials, "
            f"{here} run here, {len(sweep.trials) - here} reused from an earlier sweep",
            file=sys.stderr,
        )
    listed = sum(len(s.trials) for _, s in study.sweeps)
    kinds = Counter(t.trial.spec.kind for t in trials.values())
    by_kind = ", ".join(f"{n} {kind}" for kind, n in sorted(kinds.items()))
    print(
        f"{study.name}: {len(study.sweeps)} sweeps, {listed} trials listed, {len(trials)} "
        f"distinct to run ({by_kind})",
        file=sys.stderr,
    )


def _print_study(summary, uri: str, experiment: str) -> None:
    """Each sweep's counts, the verdicts, then where to look."""
    for s in summary.sweeps:
        print(
            f"{s.name}: {s.total} trials, {s.ran} run now, {s.reused} reused, "
            f"{len(s.failures)} failed, {s.wall_s:.0f} s"
        )
    print(f"\n{summary.index.overview}\n")
    print(
        f"study {summary.name}: {summary.total} distinct trials, {summary.ran} run now, {len(summary.failures)} failed, {summary.wall_s:.0f} s"
    )
    for f in summary.failures[:5]:
        print(f"  failed {f.trial_id}: {f.error}")
    print(f"Index: {summary.index.path}")
    print(_dashboard(uri, experiment))


def _cmd_study(args) -> int:
    """Like sweep: an interrupt ends the study's run and the running sweep's KILLED; rerun to
    resume."""
    # First: a bad file or --set stops here, before any store or Ray.
    study = load_study(args.study, parse_sets(args.set))
    if args.dry_run:
        _print_study_trials(study)
        return 0
    reports = [study.experiment, *study.sweep_names]
    opts = _options(args, reports, [t.trial.spec for t in study.trials().values()])
    with orderly_stop():
        summary = run_study(study, opts)
    _print_study(summary, opts.tracking_uri, study.experiment)
    return 1 if summary.failures else 0


def _cmd_ui(args) -> int:
    """Serves the store and prints the address of the experiment in its view (its runs with the
    study's columns) once it answers; a server's store is served already."""
    uri = resolve_uri(args.tracking_uri)
    check_uri(uri)
    base = uri.rstrip("/") if is_server(uri) else f"http://127.0.0.1:{args.port}"
    found = viewed_experiment(uri, args.experiment)
    where = base if found is None else view_url(base, found.experiment_id)
    named = "" if found is None else f"experiment '{found.name}', "
    if is_server(uri):
        print(f"MLflow dashboard: {where}  ({named}already served)")
        return 0
    ready = f"MLflow dashboard: {where}  ({named}store {redact(uri)}; Ctrl-C stops it)"
    mlflow = str(Path(sys.executable).with_name("mlflow"))
    root = artifact_root(uri)
    cmd = [mlflow, "ui", "--default-artifact-root", root.as_uri()]
    cmd += ["--artifacts-destination", str(root), "--host", "127.0.0.1", "--port", str(args.port)]
    # The store's URI through the environment MLflow reads it from, not argv: a command line is
    # anyone's to read (ps), and the URI may carry a password.
    return serve(cmd, args.port, ready, env={UI_URI_ENV: uri})


def _cmd_archive(args) -> int:
    """The store as one file that `--resume-from` restores on another machine."""
    uri = resolve_uri(args.tracking_uri)
    check_uri(uri)
    out = write_archive(uri, args.out)
    print(f"Archive: {args.out} ({out['bytes'] / 2**20:.1f} MiB, {out['artifacts']} artifacts)")
    if out["bytes"] > LIMIT_BYTES:
        print(
            f"warning: the archive is over {LIMIT_BYTES // 2**20} MiB; a job's way out may cap "
            "file sizes", file=sys.stderr,
        )  # fmt: skip
    return 0


def _warn(line: str) -> None:
    print(f"warning: {line}", file=sys.stderr)


def _cmd_plan(args) -> int:
    try:
        source = str(args.source) if args.source else None
        print(plan.main(args.N, source, args.reports_dir, args.regime, args.json, _warn))
    except ValueError as e:
        raise BadInput("plan", "", str(e)) from None
    return 0


COMMANDS = {
    "sweep": _cmd_sweep, "study": _cmd_study, "expand": _cmd_expand, "report": _cmd_report,
    "ui": _cmd_ui, "plan": _cmd_plan, "archive": _cmd_archive,
}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    debug = getattr(args, "debug", False)
    if not debug:
        # MLflow logs a traceback for every store call that fails: thousands of lines once a
        # store turns read-only. The fault's own traceback, with its causes, goes to a log file.
        logging.getLogger("mlflow.store.db.utils").setLevel(logging.CRITICAL)
    try:
        handler = COMMANDS.get(args.command) or args.func
        return handler(args)
    except BadInput as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except StoreFault as e:
        if debug:
            traceback.print_exception(e)
        where = "" if debug else f" ({write_log(e)})"
        print(f"error: the store failed: {e}{where}", file=sys.stderr)
        return FAULT_EXIT
    except KeyboardInterrupt:
        print("interrupted: rerun the same command to resume", file=sys.stderr)
        return 130
