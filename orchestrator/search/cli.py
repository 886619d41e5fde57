"""The commands: `search` and `optuna-ui` registered on the orchestrator's parser,
options_from_args checking every flag before anything starts, cmd_search running the search
and printing its summary, and cmd_optuna_ui serving optuna-dashboard on 127.0.0.1."""

from __future__ import annotations

import argparse
import sys

from orchestrator.engine.cluster import add_address_flag, check_ray_address
from orchestrator.engine.driver import orderly_stop, with_installed_driver
from orchestrator.engine.errors import BadInput
from orchestrator.engine.faults import add_debug_flag
from orchestrator.engine.preflight import add_reports_dir, preflight
from orchestrator.engine.redaction import redact
from orchestrator.engine.serving import serve
from orchestrator.engine.sweepfile import MAX_SEEDS, MAX_TRIALS
from orchestrator.engine.tracking import check_uri, resolve_uri
from orchestrator.search.loop import SearchSummary, run_search
from orchestrator.search.options import SearchOptions, base_name, build_plan, study_name
from orchestrator.search.report import kstar_table, report_folder
from orchestrator.search.storage import SAMPLERS, check_sampler, check_storage
from workers.cost import logs_model

DEFAULT_STORAGE = "sqlite:///optuna.db"
DEFAULT_UI_PORT = 8080


def options_from_args(args: argparse.Namespace) -> SearchOptions:
    """Every check that can fail, in flag order, before anything is written or started."""
    if not 1 <= args.trials <= MAX_TRIALS:
        raise BadInput(
            "--trials", "", f"TRIALS = {args.trials} is not in 1..{MAX_TRIALS:,}",
            "pass --trials 40, or run a longer search as several resumed ones",
        )  # fmt: skip
    if not 1 <= args.seeds <= MAX_SEEDS:
        raise BadInput(
            "--seeds", "", f"{args.seeds} seeds: need 1..{MAX_SEEDS}", "pass --seeds 2"
        )  # fmt: skip
    if args.batch is not None and args.batch < 1:
        raise BadInput("--batch", "", f"{args.batch} is below 1", "leave it out for the default")
    check_sampler(args.sampler)
    base = base_name(args.task, args.base)
    plan = build_plan(
        args.N, base, args.task, args.set, args.objective, args.weights, args.seeds, args.ranks
    )
    args.storage = with_installed_driver(args.storage)
    check_storage(args.storage)
    uri = resolve_uri(args.tracking_uri)
    check_uri(uri)
    name = args.study or study_name(base, args.task, args.N)
    trials = args.trials * args.seeds
    models = trials if logs_model(plan.example()) else 0
    preflight(uri, [report_folder(args.reports_dir, name)], trials, models)
    ray_address = check_ray_address(args.address)
    return SearchOptions(
        plan=plan,
        study=name,
        base=base,
        task=args.task,
        trials=args.trials,
        storage=args.storage,
        tracking_uri=uri,
        sampler=args.sampler,
        seed=args.seed,
        batch=args.batch,
        num_cpus=args.num_cpus,
        reports_dir=args.reports_dir,
        ray_address=ray_address,
    )


def print_summary(s: SearchSummary, opts: SearchOptions) -> None:
    print(
        f"study '{s.study}': {s.finished} finished trials (target {s.target}), {s.ran} run now, "
        f"{s.failed} failed, {len(s.lost)} lost trials re-enqueued, {s.wall_s:.0f} s"
    )
    if s.rows:
        print(kstar_table(s.rows))
    print(f"Report: {s.report / 'summary.md'}")
    print(
        f"Optuna dashboard: make optuna-ui (http://127.0.0.1:{DEFAULT_UI_PORT}), study '{s.study}'"
    )
    print(f"MLflow: experiment '{s.study}' in {redact(opts.tracking_uri)} (make ui)")


def cmd_search(args: argparse.Namespace) -> int:
    """Bad input, a store's fault and interrupts propagate to orchestrator.cli.main, which turns
    them into exit codes 2, 3 and 130 like every other command; running trials are requeued on
    each."""
    opts = options_from_args(args)
    with orderly_stop():
        summary = run_search(opts)
    print_summary(summary, opts)
    return 0 if summary.reached else 1


STORAGE_ENV = "ANCHORSWEEP_OPTUNA_STORAGE"
"""Where optuna-ui hands the storage URL to the dashboard's process."""


def cmd_optuna_ui(args: argparse.Namespace) -> int:
    """Serves optuna-dashboard for the storage on 127.0.0.1, printing its address once it
    answers."""
    args.storage = with_installed_driver(args.storage)
    check_storage(args.storage)  # a BadInput: exit code 2 in orchestrator.cli.main
    # The storage URL reaches the server through its environment, not a command line of its
    # own, where it and any password in it would be anyone's to read (ps).
    code = (
        "import os; from optuna_dashboard import run_server; "
        f"run_server(os.environ[{STORAGE_ENV!r}], host='127.0.0.1', port={args.port})"
    )
    where = f"storage {redact(args.storage)}; Ctrl-C stops it"
    ready = f"Optuna dashboard: http://127.0.0.1:{args.port}  ({where})"
    return serve([sys.executable, "-c", code], args.port, ready, env={STORAGE_ENV: args.storage})


def add_search_commands(subparsers) -> None:
    """Registers `search` and `optuna-ui` on an argparse subparsers object; each sets
    args.func(args) -> exit code."""
    s = subparsers.add_parser(
        "search", help="Optuna search over the budget split (creates or resumes the study)"
    )
    s.add_argument("--N", type=int, required=True, help="the budget N")
    s.add_argument(
        "--trials",
        type=int,
        default=40,
        help="finished trials the study should hold (TRIALS; default 40)",
    )
    s.add_argument(
        "--task",
        default="stack",
        help="stack (default), place, push, or surrogate (the analytic surrogate base, whose "
        "method is anchor: Stage 1 only, so the search is over K and the layout with N_A = N; "
        "--set method=aca searches the whole split)",
    )
    s.add_argument(
        "--base", help="named base (default: surrogate for --task surrogate, else franka_stack)"
    )
    s.add_argument(
        "--seeds", type=int, default=2, help="seeds each trial is averaged over (S; default 2)"
    )
    s.add_argument("--sampler", default="tpe", help=f"one of {', '.join(SAMPLERS)} (default tpe)")
    s.add_argument(
        "--objective", default="mean", help="mean of S@1..S@3 (default), s3, or weighted"
    )
    s.add_argument(
        "--weights",
        help="S@1,S@2,S@3 weights of --objective weighted (default: region areas 0.25,0.5,0.9)",
    )
    s.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="hold a spec field fixed (repeatable): e.g. sigma=0.1, method=aca; fixing layout, radius or lora.rank takes it out of the space",
    )
    s.add_argument(
        "--ranks",
        help="also search the Stage-2 LoRA rank over these values, e.g. 4,8,16,32 (sim, ACA)",
    )
    s.add_argument(
        "--storage", default=DEFAULT_STORAGE, help=f"Optuna storage URL (default {DEFAULT_STORAGE})"
    )
    s.add_argument(
        "--tracking-uri",
        help="MLflow tracking URI (default: $MLFLOW_TRACKING_URI, else sqlite:///mlflow.db)",
    )
    s.add_argument(
        "--batch", type=int, help="trials asked together (default: cohort capacity // seeds)"
    )
    s.add_argument("--seed", type=int, default=0, help="sampler seed (default 0)")
    s.add_argument("--study", help="study name (default: <base>-<task>-N<N>)")
    s.add_argument("--num-cpus", type=int, help="CPUs of a local Ray cluster (default: all)")
    add_address_flag(s)
    add_reports_dir(s)
    add_debug_flag(s)
    s.set_defaults(func=cmd_search)
    u = subparsers.add_parser(
        "optuna-ui", help="serve optuna-dashboard for the study storage on 127.0.0.1"
    )
    u.add_argument(
        "--storage", default=DEFAULT_STORAGE, help=f"Optuna storage URL (default {DEFAULT_STORAGE})"
    )
    u.add_argument("--port", type=int, default=DEFAULT_UI_PORT)
    u.set_defaults(func=cmd_optuna_ui)
