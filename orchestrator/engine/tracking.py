"""MLflow I/O: the tracking URI, one experiment per sweep, trial runs and what is logged to them.

MLflow is an output: results reach the driver through Ray, and the driver is the only process
that writes here. Run layout: a parent run per invocation, a child run per trial named by its
trial id, carrying every spec field as a param, the metrics, curves as step metrics, tags and the
spec JSON, arrays and map PNGs as artifacts. A pretrained base (workers.pretrain) has a run of
its own, `base-<key>`, tagged kind=base and role base, so that nothing which reads trial runs
(the ledger, reports, resume) ever sees it.

The dashboard is told how to show an experiment through MLflow's own tags: the experiment's
description, its kind (the runs table, not the GenAI pages), and a shared view state (the runs
listed, their order and columns) that view_url names; every run carries a description too.
"""

from __future__ import annotations

import getpass
import json
import os
import subprocess
import tempfile
import time
import urllib.request
from collections.abc import Iterator, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from orchestrator.engine.artifacts import write_trial_artifacts
from orchestrator.engine.driver import (
    log_metrics,
    log_params,
    open_once_created,
    with_installed_driver,
)
from orchestrator.engine.errors import BadInput
from orchestrator.engine.faults import RidingClient
from orchestrator.engine.redaction import redact
from workers.keys import base_key, base_params
from workers.spec import TrialResult, TrialSpec

# MLflow prints a "View run" line to stdout whenever a run ends, which would shred the bar.
os.environ.setdefault("MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT", "true")

DEFAULT_URI = "sqlite:///mlflow.db"
ARTIFACT_DIR = "mlartifacts"
"""The folder of a database store's artifacts: beside a SQLite file, else in the working
directory (a server stores its own)."""
_SCHEMES = ("sqlite", "postgresql", "mysql", "mssql", "http", "https", "file")

TAG_ROLE = "anchorsweep.role"
TAG_OWNER = "anchorsweep.owner"
TAG_ERROR = "anchorsweep.error"
TAG_BASE = "base_key"
TAG_NOTE = "mlflow.note.content"
"""MLflow's description of an experiment or a run (Markdown)."""
TAG_KIND = "mlflow.experimentKind"
VIEW_KEY = "anchorsweep"
"""The share key of the view an experiment opens in: its tag mlflow.sharedViewState.<key>."""
TAG_VIEW = f"mlflow.sharedViewState.{VIEW_KEY}"
VIEW_NAME = "anchorsweep: trials"
COMPUTE_S = "time.compute_s"
"""Seconds the Ray task that computed a trial's cohort ran on its worker. A run's start is its
claim and its end comes once everything is logged, so its Duration also counts queueing and
logging, and MLflow lets no run's start move."""


@dataclass(frozen=True)
class Store:
    """An open tracking store and the experiment of one sweep."""

    client: RidingClient
    """An MlflowClient whose calls ride out a store that is away for a while."""
    uri: str
    experiment_id: str
    shared_ids: tuple[str, ...] = ()
    """The experiments of the other sweeps of a study (orchestrator.study.run): their trial runs
    count here as well, so that a trial finished, or held, in one is so in every one."""

    @property
    def ledger_ids(self) -> list[str]:
        """The experiments whose trial runs make this sweep's ledger."""
        return [self.experiment_id, *self.shared_ids]


@dataclass(frozen=True)
class View:
    """How the dashboard opens an experiment: its description, the runs of one role, best
    first by one metric, with these params and metrics as columns."""

    note: str
    role: str
    params: tuple[str, ...]
    metrics: tuple[str, ...]
    order_by: str = "S_mean"

    def tags(self) -> dict[str, str]:
        """The experiment tags that say it. The view is one of the UI's saved views: an envelope
        with its name and its state as a JSON string (timestamps only order the Views list,
        and fixed ones leave the tag unchanged from one invocation to the next)."""
        columns = [f"params.`{p}`" for p in self.params]
        columns += [f"metrics.`{m}`" for m in self.metrics]
        state = {
            "searchFilter": f"tags.`{TAG_ROLE}` = '{self.role}'",
            "orderByKey": f"metrics.`{self.order_by}`",
            "orderByAsc": False,
            "selectedColumns": columns,
            "columnOrder": columns,
        }
        view = {"name": VIEW_NAME, "createdAt": 0, "updatedAt": 0, "state": json.dumps(state)}
        kind = "custom_model_development"
        return {TAG_NOTE: self.note, TAG_KIND: kind, TAG_VIEW: json.dumps(view)}


def view_url(base: str, experiment_id: str) -> str:
    """The dashboard's address of an experiment's runs in its view (MLflow's UI otherwise
    opens on its GenAI pages)."""
    query = f"viewStateShareKey={VIEW_KEY}&workflowType=machine_learning"
    return f"{base.rstrip('/')}/#/experiments/{experiment_id}/runs?{query}"


@dataclass(frozen=True)
class TrialRun:
    """One (not deleted) trial run as read back from the store."""

    run_id: str
    trial_id: str
    status: str
    owner: str
    """The parent run id of the invocation that created it."""
    metrics: Mapping[str, float]
    experiment_id: str
    device: str = ""
    """Where it ran ('cuda', 'cpu'), as its worker said."""


def resolve_uri(flag: str | None) -> str:
    """--tracking-uri, else MLFLOW_TRACKING_URI, else the local SQLite default (a plain
    postgresql:// URL gets the installed driver). A flag given empty stays empty, for check_uri
    to refuse: falling back would write to a store the command line did not name."""
    chosen = flag if flag is not None else os.environ.get("MLFLOW_TRACKING_URI") or DEFAULT_URI
    return with_installed_driver(chosen)


def sqlite_path(uri: str) -> Path | None:
    """The file of a SQLite store ('sqlite:///m.db' is relative, 'sqlite:////m.db' absolute)."""
    return Path(uri.removeprefix("sqlite:///")) if uri.startswith("sqlite:///") else None


def check_uri(uri: str) -> None:
    """Rejects a tracking URI that cannot work, before anything is written or started."""
    if not uri.strip():
        raise BadInput(
            "--tracking-uri", "", "is empty",
            f"give a store's URI, or leave the flag out for $MLFLOW_TRACKING_URI or {DEFAULT_URI}",
        )  # fmt: skip
    scheme = uri.split(":", 1)[0].split("+", 1)[0] if ":" in uri else ""
    if scheme not in _SCHEMES:
        raise BadInput(
            "--tracking-uri",
            "",
            f"{redact(uri)!r} has no known scheme",
            f"use one of {', '.join(s + '://' for s in _SCHEMES)}",
        )
    if scheme == "sqlite":
        folder = (sqlite_path(uri) or Path(uri)).parent
        if not folder.is_dir():
            raise BadInput(
                "--tracking-uri",
                "",
                f"folder {str(folder)!r} does not exist",
                "create it or fix the path",
            )
    if scheme in ("postgresql", "mysql", "mssql"):
        _check_database(uri)
    if scheme in ("http", "https"):
        try:
            urllib.request.urlopen(f"{uri.rstrip('/')}/health", timeout=5).close()
        except OSError as e:
            raise BadInput(
                "--tracking-uri",
                "",
                redact(f"no MLflow server answers at {uri} ({e})"),
                "start it (mlflow server) or fix the URL",
            ) from None


def _check_database(uri: str) -> None:
    """Connects once, so a wrong host or name fails now rather than after MLflow's minutes of
    retries."""
    import sqlalchemy

    args = {"connect_timeout": 5} if uri.startswith("postgresql") else {}
    try:
        sqlalchemy.create_engine(uri, connect_args=args).connect().close()
    except Exception as e:  # noqa: BLE001 - driver errors have no common base
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        fix = (
            "use postgresql+psycopg2://"
            if "No module named" in first
            else "check host, port and database"
        )
        raise BadInput(
            "--tracking-uri", "", redact(f"cannot connect to {uri} ({first})"), fix
        ) from None


def is_server(uri: str) -> bool:
    return uri.startswith(("http://", "https://"))


def artifact_root(uri: str) -> Path | None:
    """Where a database store's artifacts go: beside its SQLite file, else under the working
    directory; None for a server, which stores its own. An experiment records the absolute
    folder, so the dashboard finds its artifacts wherever it is started."""
    if is_server(uri):
        return None
    if (db := sqlite_path(uri)) is not None:
        return db.resolve().parent / ARTIFACT_DIR
    return Path(ARTIFACT_DIR).resolve()


def open_store(
    uri: str, experiment: str, tags: Mapping[str, str] | None = None, shared: Sequence[str] = ()
) -> Store:
    """Opens the store and gets or creates the sweep's experiment, with `tags` set on it, and
    the `shared` ones (the study's other sweeps, by name)."""
    from mlflow import MlflowClient

    client = RidingClient.open(lambda: open_once_created(lambda: MlflowClient(uri)))
    own = _experiment_id(client, uri, experiment, dict(tags or {}))
    others = (_experiment_id(client, uri, name, {}) for name in shared if name != experiment)
    return Store(client, uri, own, tuple(others))


def _experiment_id(client, uri: str, experiment: str, tags: Mapping[str, str]) -> str:
    """The id of the experiment named `experiment`, created if missing and given `tags`; a
    deleted one is refused."""
    from mlflow.exceptions import MlflowException

    found = client.get_experiment_by_name(experiment)
    if found is None:
        root = artifact_root(uri)
        location = None if root is None else (root / experiment).as_uri()
        try:
            client.create_experiment(experiment, artifact_location=location, tags=tags)
        except MlflowException:
            found = client.get_experiment_by_name(experiment)
            if found is None:  # no other driver created it first: the creation itself failed
                raise
        else:
            found = client.get_experiment_by_name(experiment)
    if found.lifecycle_stage == "deleted":
        raise BadInput(
            "--tracking-uri",
            "",
            f"experiment {experiment!r} is deleted in {redact(uri)}",
            "restore it in the MLflow UI, or rename the sweep ('name:')",
        )
    for key, value in tags.items():
        if found.tags.get(key) != value:
            try:
                client.set_experiment_tag(found.experiment_id, key, value)
            except MlflowException:  # another driver wrote it at the same moment
                pass
    return found.experiment_id


def experiment_exists(uri: str, name: str) -> bool:
    """Whether the store holds an experiment named `name` (creating none)."""
    from mlflow import MlflowClient

    return open_once_created(lambda: MlflowClient(uri)).get_experiment_by_name(name) is not None


def viewed_experiment(uri: str, name: str | None):
    """The experiment the dashboard opens: `name`, else the sweep's or study's that started a
    run last; None for a store that holds none."""
    from mlflow import MlflowClient

    client = open_once_created(lambda: MlflowClient(uri))
    if name is None:
        ours = {
            e.experiment_id: e
            for e in client.search_experiments(filter_string=f"tags.`{TAG_VIEW}` LIKE '%'")
        }
        if not ours:
            return None
        order = ["attributes.start_time DESC"]
        last = client.search_runs(list(ours), order_by=order, max_results=1)
        return ours[last[0].info.experiment_id] if last else None
    found = client.get_experiment_by_name(name)
    if found is None:
        names = [e.name for e in client.search_experiments(max_results=20)]
        raise BadInput(
            "--experiment",
            "",
            f"no experiment {name!r} in {redact(uri)}",
            f"use one of {', '.join(names)}",
        )
    return found


SOURCE_NAME = "anchorsweep"
"""Every run's mlflow.source.name: the program that made it (the command's arguments may carry
a store's password, so they are not logged)."""
PACKAGES = ("anchorsweep", "mlflow", "ray", "optuna", "torch", "mujoco", "mujoco-warp",
            "warp-lang", "numpy", "scipy")  # fmt: skip
"""The distributions whose versions a parent run carries, as tags version.<name>."""


def _user() -> str:
    try:
        return getpass.getuser()
    except (KeyError, OSError):  # a container's uid with no passwd entry and no $USER
        return "unknown"


@lru_cache(maxsize=1)
def source_tags() -> dict[str, str]:
    """MLflow's own fields of a run's source, which its dashboard shows (Source, User, the
    commit): the repository this package lives in, its HEAD, branch and whether it has local
    changes, the program and the user. The repository's remote is left out: a URL may carry a
    token."""
    from mlflow.utils import mlflow_tags as m

    repo = Path(__file__).resolve().parents[2]
    env = {**os.environ, "GIT_OPTIONAL_LOCKS": "0"}  # read-only: never touch the index

    def git(*args: str) -> str:
        out = subprocess.run(["git", *args], cwd=repo, env=env, capture_output=True, text=True)
        return out.stdout.strip() if out.returncode == 0 else ""

    tags = {
        m.MLFLOW_SOURCE_NAME: SOURCE_NAME,
        m.MLFLOW_SOURCE_TYPE: "LOCAL",
        m.MLFLOW_USER: _user(),
    }
    head = git("rev-parse", "HEAD")
    if head:  # an installed copy outside a checkout has no commit to name
        dirty = git("status", "--porcelain", "--untracked-files=no")
        tags |= {m.MLFLOW_GIT_COMMIT: head, m.MLFLOW_GIT_DIRTY: str(bool(dirty)).lower()}
        tags[m.MLFLOW_GIT_BRANCH] = git("rev-parse", "--abbrev-ref", "HEAD")
    return tags


@lru_cache(maxsize=1)
def version_tags() -> dict[str, str]:
    """version.<name>: the installed version of each of PACKAGES (those not installed left out),
    for a parent run: what its trials ran with."""
    import importlib.metadata

    out = {}
    for name in PACKAGES:
        try:
            out[f"version.{name}"] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            pass
    return out


def trial_run_name(spec: TrialSpec) -> str:
    """A trial run's name, readable in the dashboard's list; its id is the tag trial_id (two
    trials of a sweep that differ in other fields share a name, never an id)."""
    return f"N{spec.N}-K{spec.K}-{spec.method}-s{spec.seed}"


def trial_runs(store: Store, where: str = "") -> Iterator[TrialRun]:
    """Every active trial run of the ledger's experiments (that matches the filter `where`),
    paged."""
    from mlflow.entities import ViewType

    query = f"tags.`{TAG_ROLE}` = 'trial'" + (f" and {where}" if where else "")
    token = None
    while True:
        page = store.client.search_runs(
            store.ledger_ids,
            filter_string=query,
            run_view_type=ViewType.ACTIVE_ONLY,
            max_results=1000,
            page_token=token,
        )
        for run in page:
            tags = run.data.tags
            yield TrialRun(
                run.info.run_id,
                tags.get("trial_id", ""),
                run.info.status,
                tags.get(TAG_OWNER, ""),
                dict(run.data.metrics),
                run.info.experiment_id,
                tags.get("device", ""),
            )
        token = page.token
        if not token:
            return


def describe_split(spec: TrialSpec) -> str:
    """What a trial spends its budget on, in one line (runs' descriptions start with it)."""
    split = f"N = {spec.N}: N_A {spec.N_A}, N_probe {spec.N_probe}, N_bd {spec.N_bd}"
    anchors = f"K = {spec.K} ({spec.layout})" if spec.K else "K = 0 (diverse)"
    return f"{spec.method} on {spec.task}, {split}; {anchors}, k = {spec.k}"


def create_trial_run(store: Store, spec: TrialSpec, parent_id: str) -> str:
    """A RUNNING child run for one trial, with its tags and every spec field as a param."""
    tags = {
        TAG_NOTE: f"{describe_split(spec)}, seed {spec.seed}",
        TAG_ROLE: "trial",
        TAG_OWNER: parent_id,
        "mlflow.parentRunId": parent_id,
        "trial_id": spec.trial_id,
        "method": spec.method,
        "task": spec.task,
        "kind": spec.kind,
        **source_tags(),
    }
    run = store.client.create_run(store.experiment_id, run_name=trial_run_name(spec), tags=tags)
    log_params(store.client, run.info.run_id, spec.flat_params())
    return run.info.run_id


def _scalars(result: TrialResult) -> dict[str, float]:
    """The values logged once (step 0): the worker's metrics, its timings as time.<name>, the
    compute interval where the result came through Ray, and episodes_per_region."""
    out = {**result.metrics, **{f"time.{k}": v for k, v in result.timings.items()}}
    if {"start", "end"} <= result.placement.keys():
        out[COMPUTE_S] = result.placement["end"] - result.placement["start"]
    out["episodes_per_region"] = result.episodes_per_region
    return {k: float(v) for k, v in out.items()}


def trial_metrics(result: TrialResult) -> dict[str, float]:
    """Every metric of the trial's run as the store gives it back (a step metric by its last
    value): a record built from a fresh result has the keys and values of one read back."""
    last = {name: float(values[-1]) for name, values in result.curves.items() if values}
    return {**_scalars(result), **last}


def _metrics(result: TrialResult) -> list:
    from mlflow.entities import Metric

    now = int(time.time() * 1000)
    out = [Metric(k, v, now, 0) for k, v in _scalars(result).items()]
    for name, values in result.curves.items():
        out += [Metric(name, float(v), now, step) for step, v in enumerate(values)]
    return out


def finish_trial_run(store: Store, run_id: str, result: TrialResult) -> None:
    """Logs a result and only then marks the run FINISHED, so FINISHED means fully logged."""
    from mlflow.entities import RunTag

    tags = [RunTag("device", result.device)]
    if result.matmul:
        tags.append(RunTag("matmul", result.matmul))
    if result.graphs:
        tags.append(RunTag("cuda_graph", result.graphs))
    log_metrics(store.client, run_id, _metrics(result), tags)
    with tempfile.TemporaryDirectory() as tmp:
        write_trial_artifacts(result, Path(tmp))
        store.client.log_artifacts(run_id, tmp)
    if result.demos:
        log_demos(store, run_id, result)
    if result.checkpoint:
        log_policy(store, run_id, result)
    store.client.set_terminated(run_id, "FINISHED")


DATASET_CONTEXT = "training"
POLICY_FILE = "policy.safetensors"
CONFIG_FILE = "config.json"


def demos_dataset(result: TrialResult):
    """The trial's demonstrations as an MLflow dataset: named by the trial, with the worker's
    digest and profile. They are not stored (collecting is cheap, and pixel frames are large);
    its source says how to get them back, for a dashboard reader: the same spec and seed
    collect them again, which `anchorsweep export` checks against this digest."""
    from mlflow.data.code_dataset_source import CodeDatasetSource
    from mlflow.data.meta_dataset import MetaDataset

    class Demonstrations(MetaDataset):
        """A MetaDataset with a profile (MLflow's has none)."""

        @property
        def profile(self):
            return result.demos["profile"]

        def to_dict(self):
            return {**super().to_dict(), "profile": json.dumps(self.profile)}

    spec = result.spec
    source = CodeDatasetSource(
        {
            "mlflow.source.name": SOURCE_NAME,
            "trial_id": spec.trial_id,
            "data_id": spec.data_id,
            "export": f"anchorsweep export {spec.trial_id} --format lerobot OUT",
        }
    )
    return Demonstrations(source, f"demos-{spec.trial_id}", result.demos["digest"])


def log_demos(store: Store, run_id: str, result: TrialResult) -> None:
    """The dashboard's Datasets column: the trial's demonstrations as its training input."""
    from mlflow.entities import DatasetInput, InputTag
    from mlflow.utils.mlflow_tags import MLFLOW_DATASET_CONTEXT

    entity = demos_dataset(result)._to_mlflow_entity()
    context = InputTag(MLFLOW_DATASET_CONTEXT, DATASET_CONTEXT)
    store.client.log_inputs(run_id, [DatasetInput(entity, [context])])


def log_policy(store: Store, run_id: str, result: TrialResult) -> None:
    """The dashboard's Models column: the final policy as a logged model of the run (its
    checkpoint and config.json, the policy's config with the spec it was trained for), READY
    once its files are in. The policy config's fields are the model's params."""
    from mlflow.entities import LoggedModelOutput, LoggedModelStatus

    spec, config = result.spec, checkpoint_config(result.checkpoint)
    params = {k: json.dumps(v) for k, v in config["policy"].items()}
    model = store.client.create_logged_model(
        store.experiment_id, name=trial_run_name(spec), source_run_id=run_id,
        tags={"trial_id": spec.trial_id, "kind": spec.policy.kind}, params=params,
        model_type="policy",
    )  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / POLICY_FILE).write_bytes(result.checkpoint)
        about = {"trial_id": spec.trial_id, **config, "spec": spec.model_dump(mode="json")}
        (Path(tmp) / CONFIG_FILE).write_text(json.dumps(about, indent=2))
        store.client.log_model_artifacts(model.model_id, tmp)
    store.client.finalize_logged_model(model.model_id, LoggedModelStatus.READY)
    store.client.log_outputs(run_id, [LoggedModelOutput(model.model_id, step=0)])


def checkpoint_config(checkpoint: bytes) -> dict:
    """The policy's and its adapters' configs from a checkpoint's safetensors header (8 bytes
    of length, then JSON), read without torch, which the driver never loads."""
    size = int.from_bytes(checkpoint[:8], "little")
    meta = json.loads(checkpoint[8 : 8 + size])["__metadata__"]
    return {
        "format": meta["format"],
        "policy": json.loads(meta["config"]),
        "lora": json.loads(meta["lora"]),
    }


def finished_bases(store: Store) -> set[str]:
    """Base keys with a FINISHED, active base run in the ledger's experiments (a sweep has few
    bases)."""
    from mlflow.entities import ViewType

    runs = store.client.search_runs(
        store.ledger_ids,
        filter_string=f"tags.`{TAG_ROLE}` = 'base' and attributes.status = 'FINISHED'",
        run_view_type=ViewType.ACTIVE_ONLY,
        max_results=1000,
    )
    return {run.data.tags.get(TAG_BASE, "") for run in runs}


def create_base_run(store: Store, spec: TrialSpec, parent_id: str) -> str:
    """A RUNNING child run for the pretrained base of `spec`, with every field that determines
    the base as a param."""
    key = base_key(spec)
    tags = {
        TAG_NOTE: f"Pretrained base {key} of task {spec.task}: not a trial; the trials with "
        "this base_key fine-tune it",
        TAG_ROLE: "base",
        "mlflow.parentRunId": parent_id,
        TAG_BASE: key,
        "kind": "base",
        "task": spec.task,
        **source_tags(),
    }
    run = store.client.create_run(store.experiment_id, run_name=f"base-{key}", tags=tags)
    log_params(store.client, run.info.run_id, base_params(spec))
    return run.info.run_id


def finish_base_run(
    store: Store, run_id: str, info: Mapping[str, float], checkpoint: bytes
) -> None:
    """Logs the base's info as metrics and its checkpoint as an artifact, then FINISHED."""
    from mlflow.entities import Metric

    now = int(time.time() * 1000)
    log_metrics(store.client, run_id, [Metric(k, float(v), now, 0) for k, v in info.items()])
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "base.safetensors"
        path.write_bytes(checkpoint)
        store.client.log_artifact(run_id, str(path))
    store.client.set_terminated(run_id, "FINISHED")


def fail_trial_run(store: Store, run_id: str, error: str, detail: str) -> None:
    store.client.set_tag(run_id, TAG_ERROR, error)
    store.client.log_text(run_id, detail, "error.txt")
    store.client.set_terminated(run_id, "FAILED")


def discard_run(store: Store, run_id: str, status: str = "FAILED") -> None:
    """Ends a run that must not count (a dead driver's claim, a lost race) and deletes it.
    Deleted runs stay visible in the UI's 'deleted' view; a concurrent deletion is fine."""
    from mlflow.exceptions import MlflowException

    try:
        if store.client.get_run(run_id).info.status == "RUNNING":
            store.client.set_terminated(run_id, status)
        store.client.delete_run(run_id)
    except MlflowException:
        pass


RELEASE_THREADS = 16
"""Concurrent requests that release_claims makes of a tracking server (which has no batch call)."""


def release_claims(store: Store, owner: str, status: str) -> None:
    """Ends `status` and deletes every RUNNING trial run of parent run `owner`, as discard_run
    does one run: in one UPDATE statement on a database store, where a stop's hundreds of
    claims would otherwise take three calls each (seconds under load, past a container's grace
    period), and in concurrent requests to a server."""
    from mlflow.store.tracking.sqlalchemy_store import SqlAlchemyStore

    backend = store.client._tracking_client.store
    if isinstance(backend, SqlAlchemyStore):
        store.client.ride(_release_in_database, backend, owner, status)
        return
    query = f"tags.`{TAG_OWNER}` = '{owner}' and attributes.status = 'RUNNING'"
    runs = [r.run_id for r in trial_runs(store, query)]
    with ThreadPoolExecutor(RELEASE_THREADS) as pool:
        list(pool.map(lambda run_id: discard_run(store, run_id, status), runs))


def _release_in_database(backend, owner: str, status: str) -> None:
    """release_claims on MLflow's own tables: a run's status, end and deletion are columns of
    `runs`, which is all that set_terminated and delete_run change for a run with no GenAI
    assessments (whose rows delete_run also removes), as trial runs are."""
    from mlflow.entities import LifecycleStage
    from mlflow.store.tracking.dbmodels.models import SqlRun, SqlTag
    from sqlalchemy import select

    now = int(time.time() * 1000)
    owned = select(SqlTag.run_uuid).where(SqlTag.key == TAG_OWNER, SqlTag.value == owner)
    ended = {
        SqlRun.status: status,
        SqlRun.end_time: now,
        SqlRun.lifecycle_stage: LifecycleStage.DELETED,
        SqlRun.deleted_time: now,
    }
    with backend.ManagedSessionMaker(read_only=False) as session:
        session.query(SqlRun).filter(
            SqlRun.run_uuid.in_(owned),
            SqlRun.status == "RUNNING",
            SqlRun.lifecycle_stage == LifecycleStage.ACTIVE,
        ).update(ended, synchronize_session=False)
