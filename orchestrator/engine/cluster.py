"""Ray: join the cluster named by RAY_ADDRESS, or start a local one bound to 127.0.0.1 only."""

from __future__ import annotations

import logging
import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from orchestrator.engine.driver import proc_stat, stop_at_once
from orchestrator.engine.errors import BadInput

COHORTS_PER_GPU = 2
"""Cohort tasks sharing each GPU in a sweep unless --cohorts-per-gpu says otherwise. Two, so that
one cohort's host-bound simulation overlaps the other's training on the same card, at twice the
memory (bench/README.md has the measurement). A sweep of one cohort is halved to fill both
slots."""


def check_cohorts_per_gpu(n: int) -> None:
    if n < 1:
        raise ValueError(f"cohorts_per_gpu: {n} must be >= 1")


@dataclass(frozen=True)
class Cluster:
    """What the sweep needs to know about the Ray cluster it runs on."""

    address: str
    cpus: int
    gpus: int
    cohorts_per_gpu: int = 1
    """Cohort tasks sharing one GPU: while one launches its simulation kernels (host-bound),
    another's training fills the GPU."""

    def __post_init__(self) -> None:
        check_cohorts_per_gpu(self.cohorts_per_gpu)

    @property
    def device(self) -> str:
        """The device a cohort task gets: (a share of) one GPU where the cluster has any, else CPU."""
        return "cuda" if self.gpus else "cpu"

    @property
    def slots(self) -> int:
        """How many cohort tasks run at once (cohorts_per_gpu per GPU, else one per CPU)."""
        return max(1, self.gpus * self.cohorts_per_gpu or self.cpus)

    def task_options(self) -> dict[str, float]:
        return {"num_gpus": 1 / self.cohorts_per_gpu} if self.gpus else {"num_cpus": 1}


PROBE_S = 3.0
"""How long the probe of a cluster's address waits for a TCP connection."""


def check_ray_address(flag: str | None) -> str | None:
    """The Ray cluster a run joins: --address, else RAY_ADDRESS, else None (a local one starts),
    once its head accepts a TCP connection. Ray's own client retries an absent head for about
    three minutes; the probe answers in PROBE_S at most, before any store is opened. 'auto' and
    'local' name no host to probe and are left to Ray."""
    where = "--address" if flag is not None else "RAY_ADDRESS"
    address = flag if flag is not None else os.environ.get("RAY_ADDRESS", "")
    fix = "give the head's host:port (ray start --head prints it), or leave it out for a local cluster"
    if not address.strip():
        if flag is not None:
            raise BadInput(where, "", "is empty", fix)
        return None
    if address in ("auto", "local"):
        return address
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit():
        raise BadInput(where, "", f"{address!r} is not host:port", fix)
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=PROBE_S).close()
    except OSError as e:
        raise BadInput(
            where, "", f"no Ray cluster answers at {address} ({e.strerror or e})",
            f"start its head (ray start --head --port {port}), or leave {where} out for a "
            "local cluster",
        ) from None  # fmt: skip
    return address


def add_address_flag(p) -> None:
    """--address on an argparse parser of a command that runs trials on Ray."""
    p.add_argument(
        "--address",
        help="host:port of a Ray cluster's head to join (default: $RAY_ADDRESS, else a local "
        "cluster on 127.0.0.1)",
    )


def _bind_loopback_only() -> None:
    """Makes a local cluster that Ray starts listen on 127.0.0.1 only.

    Ray binds its gRPC servers to all interfaces unless the node IP is loopback, and it picks
    the node IP from the routing table; its own switch for single-machine use (the one it flips
    on macOS and Windows) makes it take 127.0.0.1. Ray reads it when first imported.
    """
    os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")


def describe(ray, cohorts_per_gpu: int = 1) -> Cluster:
    res = ray.cluster_resources()
    address = ray.get_runtime_context().gcs_address
    return Cluster(address, int(res.get("CPU", 0)), int(res.get("GPU", 0)), cohorts_per_gpu)


@contextmanager
def ray_cluster(
    num_cpus: int | None = None, cohorts_per_gpu: int = 1, address: str | None = None
) -> Iterator[Cluster]:
    """Yields the cluster the sweep runs on; shuts down only a cluster (or connection) it made.

    An already initialised Ray (a test's shared cluster) is reused as it is. Otherwise
    `address` (check_ray_address's), else RAY_ADDRESS, selects an existing cluster, and without
    either a fresh local one starts: never one found through /tmp/ray, which on a shared machine
    may belong to someone else.
    """
    address = address or os.environ.get("RAY_ADDRESS")
    if not address:
        _bind_loopback_only()
    import ray

    check_cohorts_per_gpu(cohorts_per_gpu)  # before Ray starts, not once the Cluster is made
    if ray.is_initialized():
        yield describe(ray, cohorts_per_gpu)
        return
    quiet = {"logging_level": logging.WARNING, "log_to_driver": False}
    reaper = None
    try:
        with stop_at_once():
            if address:
                ray.init(address=address, **quiet)
            else:
                reaper = _start_reaper()
                ray.init(address="local", num_cpus=num_cpus, include_dashboard=False, **quiet)
        yield describe(ray, cohorts_per_gpu)
    finally:
        ray.shutdown()  # also whatever of a local cluster had started before a stop in ray.init
        if reaper is not None:  # the cluster is down: nothing is left for it to end
            reaper.kill()
            reaper.wait()


def _start_reaper() -> subprocess.Popen:
    """The watcher that ends this driver's local cluster if the driver dies without ending it
    (orchestrator.engine.reaper), in a session of its own, so that a Ctrl-C at the terminal
    reaches the driver alone."""
    stat = proc_stat(os.getpid())
    # The package this driver runs from, first on the path: the watcher runs the same code
    # whichever folder the driver was started in.
    root = str(Path(__file__).resolve().parents[2])
    code = (
        "import sys; sys.path.insert(0, sys.argv[1]); from orchestrator.engine.reaper import watch"
    )
    code += "; watch(int(sys.argv[2]), sys.argv[3])"
    return subprocess.Popen(
        [sys.executable, "-c", code, root, str(os.getpid()), stat[1] if stat else ""],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
