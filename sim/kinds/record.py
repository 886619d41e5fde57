"""The task kind record and what every kind's expert shares (sim.kinds lists the kinds).

A task kind is the behaviour a task's name does not carry: how the scripted expert moves
(its planner), which of its phases is the free-space transit the strategies' routes bow and a
pause holds, and the physical success test. Both callables run inside captured CUDA graphs
(core.graphs: sim.env.ControlStep), so they must be graph-safe: tensor ops on the device only,
no host reads, no tensors built from Python numbers on the fly (build constants once, when the
planner is made).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

SPEED = 0.25
"""Nominal cruise speed (m/s)."""


@dataclass(frozen=True)
class Waypoint:
    """What a planner commands at one control step, per world (W,)."""

    goal: torch.Tensor
    """(W, 3) where the TCP heads (m)."""
    grip: torch.Tensor
    """(W,) float: 1 closes the jaw, 0 opens it."""
    speed: torch.Tensor
    """(W,) nominal speed (m/s) toward the goal, before the operator's own speed factor."""
    yaw: torch.Tensor
    """(W,) TCP yaw (rad) about the downward home orientation."""
    reached: torch.Tensor
    """(W,) bool: the phase is over; the expert moves to `next` and restarts its timer."""
    next: torch.Tensor
    """(W,) long: the phase that follows where `reached`."""


@dataclass(frozen=True)
class TaskKind:
    name: str
    transit_phase: int
    """The expert's free-space move that a strategy's route bows and a pause holds (sim.expert's
    Difficulty): the waypoint the planner passes through `expert.transit_goal`."""
    planner: Callable[[Any], Callable[[], Waypoint]]
    """Made once per expert (sim.expert.ScriptedExpert, which sim.kinds sits below), when its
    constants go to the device; called at every step, it reads the expert's phase, timer and
    per-demonstration draws and returns the step's Waypoint."""
    success: Callable[[Any], torch.Tensor]
    """(W,) bool: the physical test on the env's (sim.env.TabletopEnv) current state, which must
    hold for the task's hold time; most kinds start from `env.rests_at_target`."""


def wrap_quarter(yaw: torch.Tensor) -> torch.Tensor:
    """Nearest equivalent yaw in [-pi/4, pi/4): the jaw and the box are symmetric under pi/2 turns."""
    return torch.remainder(yaw + math.pi / 4, math.pi / 2) - math.pi / 4
