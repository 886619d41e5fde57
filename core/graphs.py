"""CUDA graphs of torch work over persistent tensors: a few eager calls, one capture, then replays.

A graph records kernels and the addresses they touch, not Python. So a captured function must
read and write only tensors that outlive it, in place (`x.copy_(...)`, not `self.x = ...`), take
no host decisions from device values, and keep no Python state that should change per call.
Replaying it then costs one launch instead of one per kernel, which is what bounds the few
hundred small kernels of a control or training step.
"""

from __future__ import annotations

import os
from collections.abc import Callable

import torch

CUDA_GRAPH = os.environ.get("ANCHORSWEEP_CUDA_GRAPH", "1") == "1"
"""Capture and replay graphs on CUDA (ANCHORSWEEP_CUDA_GRAPH=0: launch kernel by kernel)."""
CONTROL_GRAPH = CUDA_GRAPH and os.environ.get("ANCHORSWEEP_CONTROL_GRAPH", "1") == "1"
"""Also capture the rollouts' torch work: the control step around the physics (sim.env.ControlStep)
and the policy's chunk decoding (Ensemble.chunk_sampler), which bench.check_graph compares with
kernel-by-kernel launches. ANCHORSWEEP_CONTROL_GRAPH=0 turns them off, leaving the physics and
training graphs. Read at each use, so a benchmark can clear it for a before/after pair."""


CAPTURE_FAULT = os.environ.get("ANCHORSWEEP_CAPTURE_FAULT", "0") == "1"
"""Every capture fails (GraphCaptureError) wherever a graph is asked for, on any device: the
engine's fallback (a cohort retried in a fresh worker with graphs off) is tested with it where
no GPU is. With ANCHORSWEEP_CUDA_GRAPH=0 no graph is asked for, so nothing fails."""


class GraphCaptureError(RuntimeError):
    """A CUDA graph capture failed. The process's CUDA state is not trusted after it (torch's
    current stream and allocator may still point at the abandoned capture), so the engine
    reruns the cohort in a fresh worker process with graphs off."""


class Replayed:
    """fn(*inputs) -> outputs, replayed as a CUDA graph on CUDA when `graph` is true.

    The first `warmup` calls run eagerly on a side stream, as torch asks of the calls before a
    capture (lazy initialisation, cuBLAS workspaces); each is a real call. The next call captures
    fn once (a capture only records) and replays it. From then on the inputs are copied into the
    static buffers the graph reads, and the outputs are the same tensors every call, overwritten
    by each replay: copy what must outlive the next call. A capture that fails raises, naming
    the switches that turn graphs off (GraphCaptureError). Off CUDA, or with graph false, fn
    runs eagerly every call."""

    def __init__(self, fn: Callable, device: torch.device | str, graph: bool, warmup: int = 1):
        self.fn, self.warmup = fn, warmup
        device = torch.device(device)
        self.graph = device.type == "cuda" and graph
        self._fault = graph and CAPTURE_FAULT
        self._side = torch.cuda.Stream(device) if self.graph else None
        self._calls, self._graph, self._static, self._out = 0, None, None, None

    @property
    def captured(self) -> bool:
        return self._graph is not None

    def __call__(self, *inputs: torch.Tensor):
        if self._fault:
            raise GraphCaptureError(
                f"CUDA graph capture of {self.fn} failed (ANCHORSWEEP_CAPTURE_FAULT)"
            )
        if not self.graph:
            return self.fn(*inputs)
        self._calls += 1
        if self._calls <= self.warmup:
            main = torch.cuda.current_stream(self._side.device)
            self._side.wait_stream(main)
            with torch.cuda.stream(self._side):
                out = self.fn(*inputs)
            main.wait_stream(self._side)
            return out
        if self._graph is None:
            self._static = [x.clone() for x in inputs]
            graph = torch.cuda.CUDAGraph()
            try:
                with torch.cuda.graph(graph):
                    self._out = self.fn(*self._static)
            except RuntimeError as exc:
                # No eager fallback here: a failed capture can leave torch's current stream and
                # allocator pointing at the abandoned capture, so nothing after it in this
                # process is trusted (the engine retries the cohort in a fresh one).
                raise GraphCaptureError(
                    f"CUDA graph capture of {self.fn} failed ({exc}); run with "
                    "ANCHORSWEEP_CONTROL_GRAPH=0, or ANCHORSWEEP_CUDA_GRAPH=0 for no graphs"
                ) from exc
            self._graph = graph
        for buf, x in zip(self._static, inputs, strict=True):
            buf.copy_(x)
        self._graph.replay()
        return self._out
