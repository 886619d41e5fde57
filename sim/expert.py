"""The scripted expert, the teleoperator stand-in: a batched end-effector state machine. Its
waypoints are the task kind's planner's (sim.kinds); the noise, the operators and the moves
every kind shares (the transit's bow and pause, lining up above a descent) are here.

Noise model, every term scaled by the one knob sigma (sigma = 0: the noise-free expert):
- per-demo waypoint offsets: grasp point xy ~ N(0, (3 mm sigma)^2), grasp height ~ N(0, (2 mm sigma)^2),
  approach height ~ N(0, (1 cm sigma)^2), place point xy ~ N(0, (3 mm sigma)^2);
- per-demo speed: every speed limit times exp(N(0, (0.15 sigma)^2));
- per-step action noise, temporally correlated: an AR(1) process (rho = 0.9) with stationary
  std 2 mm sigma on the position deltas and 0.01 rad sigma on the rotation deltas;
- reset jitter (applied by sim.collect, not here): a repeated nominal condition is re-placed with
  xy ~ N(0, (5 mm sigma)^2) and, for d = 3, yaw ~ N(0, (0.05 rad sigma)^2).
The expert reads the true state (privileged), not the possibly noisy observation; one built with
perceives=True reads the object position as observed, the reference a policy that sees the same
perception noise can be held to.

Beyond sigma, a Difficulty (all off by default) makes the demonstrations more like a team of
human teleoperators', each draw per demonstration and independent of its condition:
- strategies: one of `modes` transit routes, bowing sideways by up to `mode_separation` on the
  way to the target (pick-and-place) or to the push's stand-off point, the first with
  probability 1 - mode_prob; the bow shrinks as the TCP closes in, so the route is a function of
  the state and the strategy alone;
- operator noise: heavy-tailed (Student-t, 3 degrees of freedom, clipped at 4 scales) offsets of
  scale `operator_noise` on the free-space waypoints (the hovers above the grasp and the place
  point, the cruise height), which the contact waypoints then correct, so the expert still
  succeeds; the contact waypoints keep their millimetre noise;
- operators: `operators` styles (a speed and a constant hover bias of scale operator_noise),
  the same team in every trial, one operator drawn per demonstration;
- pauses: with probability `pause_prob` the demonstration holds still for 5-20 steps at the
  start of its transit, the phase's timeout extended by as much;
- success-critical offsets: xy offsets of std `grasp_offset` on the grasp point and
  `place_offset` on the place point (or, for push, the goal it pushes to), added to the sigma
  noise of those waypoints and, like it, never corrected.
A task whose fixture blocks the straight transit (Task.detour) adds its detour to the route's
bow, to a side drawn per demonstration with even odds, whatever the Difficulty.
The Difficulty record itself is sim.difficulty's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
import torch

from sim.difficulty import PLAIN, Difficulty
from sim.env import TabletopEnv
from sim.kinds.record import wrap_quarter
from sim.rotations import log_map, rot_z

AR_RHO = 0.9


@dataclass(frozen=True)
class NoiseScales:
    """Per-sigma magnitudes of the noise model (see the module docstring)."""

    grasp_xy: float = 0.003
    grasp_z: float = 0.002
    approach_z: float = 0.01
    place_xy: float = 0.003
    log_speed: float = 0.15
    step_pos: float = 0.002
    step_rot: float = 0.01
    reset_xy: float = 0.005
    reset_yaw: float = 0.05


NOISE = NoiseScales()


OPERATOR_SEED = 20_261_218
"""The team of operators is the same in every trial: styles come from this seed alone."""
STUDENT_DOF = 3
OPERATOR_LOG_SPEED = 0.2
"""Spread of the operators' log speed factors."""
PAUSE_STEPS = (5, 20)
LINE_UP = 0.025
"""With operator noise, a descent starts only within this (m) sideways of its goal."""
TRANSIT_BOW_RANGE = 0.15
"""The strategies' bow is full this far (m) from where the transit is heading, then shrinks."""


@dataclass(frozen=True)
class Demonstrator:
    """(W, ...) per-demonstration draws of a Difficulty, on the host."""

    route: np.ndarray
    """(W,) sideways bow (m) of the transit route."""
    hover: np.ndarray
    """(W, 3) offset (m) of the hover above the grasp (or the push's stand-off)."""
    place_hover: np.ndarray
    """(W, 2) offset (m) of the hover above the place point."""
    cruise: np.ndarray
    """(W,) offset (m) of the cruise height."""
    speed: np.ndarray
    """(W,) the operator's speed factor."""
    pause: np.ndarray
    """(W,) steps held still at the start of the transit (0: none)."""
    grasp: np.ndarray
    """(W, 2) uncorrected offset (m) of the grasp point."""
    place: np.ndarray
    """(W, 2) uncorrected offset (m) of the place point."""
    operator: np.ndarray
    """(W,) which operator of the team demonstrates."""
    wrap: np.ndarray
    """(W,) the object yaw (rad) at which the grasp turns a quarter (NaN: the default window)."""
    side: np.ndarray
    """(W,) +-1: the side a task's detour (sim.tasks.Task.detour) bows to, even odds."""


def _operator_styles(n: int, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """(n, 2) hover biases (m) and (n,) speed factors of a team of n operators; a team of one
    is the nominal operator."""
    if n == 1:
        return np.zeros((1, 2)), np.ones(1)
    z = np.random.default_rng(OPERATOR_SEED).standard_normal((n, 3))
    # Centred: the team is as fast as the nominal operator on average, some faster, some slower.
    return z[:, :2] * scale, np.exp(OPERATOR_LOG_SPEED * (z[:, 2] - z[:, 2].mean()))


def demonstrators(difficulty, seeds: np.ndarray) -> Demonstrator:
    """The draws of one Difficulty (or one per world) for worlds with `seeds` (W,); each
    world's draws come from its own seed, on a stream apart from the sigma noise, so a plain
    Difficulty leaves every demonstration as it was."""
    w = len(seeds)
    diffs = [difficulty] * w if isinstance(difficulty, Difficulty) else list(difficulty)
    if len(diffs) != w:
        raise ValueError(f"difficulty: {len(diffs)} given for {w} world(s)")
    out = {f.name: [] for f in fields(Demonstrator)}
    # One team per distinct difficulty, not one per world: a batch shares a handful.
    teams = {
        key: _operator_styles(*key) for key in {(d.operators, d.operator_noise) for d in diffs}
    }
    for diff, seed in zip(diffs, seeds, strict=True):
        rng = np.random.default_rng([int(seed), 11])
        mode = rng.choice(diff.modes, p=diff.mode_probs())
        t = np.clip(rng.standard_t(STUDENT_DOF, 6), -4, 4) * diff.operator_noise
        bias, speeds = teams[diff.operators, diff.operator_noise]
        who = rng.integers(diff.operators)
        pause = rng.random() < diff.pause_prob
        steps = rng.integers(PAUSE_STEPS[0], PAUSE_STEPS[1] + 1)
        out["route"].append(diff.route_offsets()[mode])
        # The hover stays above the table and the cruise above the tallest fixture.
        out["hover"].append([t[0] + bias[who, 0], t[1] + bias[who, 1], max(t[2], -0.03)])
        out["place_hover"].append([t[3] + bias[who, 0], t[4] + bias[who, 1]])
        out["cruise"].append(max(t[5], -0.03))
        out["speed"].append(speeds[who])
        out["pause"].append(steps if pause else 0)
        # Drawn last, so the draws above are those of a difficulty without offsets.
        off = rng.standard_normal(4)
        out["grasp"].append(off[:2] * diff.grasp_offset)
        out["place"].append(off[2:] * diff.place_offset)
        out["operator"].append(who)
        out["wrap"].append(np.nan if diff.wrap_yaw is None else diff.wrap_yaw)
        out["side"].append(1.0 if rng.random() < 0.5 else -1.0)  # last: nothing above moves
    return Demonstrator(**{k: np.asarray(v, dtype=np.float64) for k, v in out.items()})


HOME_DOWN = ((0.0, 1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0))
"""The home TCP orientation: pointing down."""


def _down_mat(yaw: torch.Tensor, home: torch.Tensor) -> torch.Tensor:
    """(W,) -> (W, 3, 3): the home TCP orientation `home` (3, 3) turned by yaw about z."""
    return rot_z(yaw) @ home


class ScriptedExpert:
    """Batched state machine for every world of `env`; `act()` returns (W, 7) actions. A task
    kind's planner reads `phase`, `timer`, `pause` and the per-demonstration offsets (grasp_off,
    place_off, approach_dz, cruise_dz, hover, place_hover, grip_yaw) and calls `object_pos`,
    `transit_goal` and `line_up`; act() advances the phase where the planner says."""

    def __init__(self, env: TabletopEnv, sigma, seeds, difficulty=PLAIN, perceives=False):
        """sigma and seeds: one for every world, or (W,) each; difficulty: one Difficulty or one
        per world. Each world's noise comes from its own seed alone, so a demonstration does not
        depend on which others share the batch."""
        w, dev = env.nworld, env.device
        sigma = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (w,))
        if not (np.isfinite(sigma).all() and (sigma >= 0).all()):
            raise ValueError(f"sigma: {sigma.tolist()} must be finite numbers >= 0")
        seeds = np.broadcast_to(np.asarray(seeds, dtype=np.int64), (w,))
        self.env = env
        self.perceives = perceives
        # The step counter lives on the device, so a captured graph of act() advances it.
        self.t = torch.zeros(1, dtype=torch.long, device=dev)
        # Per world: 2 grasp xy, 1 grasp z, 1 approach z, 2 place xy, 1 log speed, then AR noise.
        draws = np.stack(
            [np.random.default_rng(int(s)).standard_normal(7 + 6 * env.max_steps) for s in seeds]
        )
        z = torch.as_tensor(draws * sigma[:, None], dtype=torch.float32, device=dev)
        demo = demonstrators(difficulty, seeds)
        f64 = {"device": dev, "dtype": torch.float32}
        grasp_xy = z[:, 0:2] * NOISE.grasp_xy + torch.as_tensor(demo.grasp, **f64)
        self.grasp_off = torch.cat([grasp_xy, z[:, 2:3] * NOISE.grasp_z], 1)
        self.approach_dz = z[:, 3] * NOISE.approach_z
        self.place_off = z[:, 4:6] * NOISE.place_xy + torch.as_tensor(demo.place, **f64)
        self.speed = torch.exp(z[:, 6] * NOISE.log_speed) * torch.as_tensor(demo.speed, **f64)
        self.route = torch.as_tensor(demo.route + demo.side * env.task.detour, **f64)
        self.hover = torch.as_tensor(demo.hover, **f64)
        self.place_hover = torch.as_tensor(demo.place_hover, **f64)
        self.cruise_dz = torch.as_tensor(demo.cruise, **f64)
        self.pause = torch.as_tensor(demo.pause, device=dev, dtype=torch.long)
        self._corrects = torch.as_tensor(
            (demo.hover != 0).any(axis=1) | (demo.place_hover != 0).any(axis=1), device=dev
        )
        scale = torch.tensor([NOISE.step_pos] * 3 + [NOISE.step_rot] * 3, device=dev)
        self._eps = z[:, 7:].reshape(w, env.max_steps, 6) * scale
        self.ar = torch.zeros(w, 6, device=dev)
        self.phase = torch.zeros(w, dtype=torch.long, device=dev)
        self.timer = torch.zeros(w, dtype=torch.long, device=dev)
        wrap = torch.as_tensor(demo.wrap, **f64)
        yaw = self._object_yaw()
        # The grasp yaw is the object yaw's quarter-turn equivalent in [wrap - pi/2, wrap); NaN
        # wrap: the default window [-pi/4, pi/4), whose edges are those of the yaw range.
        window = torch.remainder(yaw - (wrap - math.pi / 2), math.pi / 2) + (wrap - math.pi / 2)
        self.grip_yaw = torch.where(torch.isnan(wrap), wrap_quarter(yaw), window)
        # Constants live on the device from here (the kind's planner builds its own): a
        # torch.tensor(...) built on CUDA inside act() is a host-to-device copy that waits for
        # the GPU, several per control step.
        self._home = torch.tensor(HOME_DOWN, device=dev, dtype=torch.float32)
        self._transit = env.task_kind.transit_phase
        self._plan = env.task_kind.planner(self)

    def _object_yaw(self) -> torch.Tensor:
        r = self.env.object_mat
        return torch.atan2(r[:, 1, 0], r[:, 0, 0])

    def object_pos(self) -> torch.Tensor:
        """(W, 3) the object position the expert goes by: true, or as observed (perceives)."""
        return self.env.perceived_object_pos if self.perceives else self.env.object_pos

    def _noise(self) -> torch.Tensor:
        """(W, 6) AR(1) step noise with the stated stationary std (already scaled by sigma)."""
        eps = self._eps.index_select(1, self.t.clamp(max=self._eps.shape[1] - 1)).squeeze(1)
        self.t += 1
        self.ar.copy_(AR_RHO * self.ar + math.sqrt(1 - AR_RHO**2) * eps)
        return self.ar

    def transit_goal(self, goal: torch.Tensor) -> torch.Tensor:
        """(W, 3) the transit waypoint `goal` moved sideways by the strategy's bow, which fades
        within TRANSIT_BOW_RANGE of it; while a pause lasts, the commanded pose itself."""
        to = goal[:, :2] - self.env.tcp_pos[:, :2]
        dist = to.norm(dim=-1, keepdim=True)
        side = torch.stack([-to[:, 1], to[:, 0]], dim=-1) / dist.clamp_min(1e-6)
        bow = self.route[:, None] * (dist / TRANSIT_BOW_RANGE).clamp(max=1.0)
        bowed = torch.cat([goal[:, :2] + side * bow, goal[:, 2:]], dim=1)
        holding = (self.phase == self._transit) & (self.timer < self.pause)
        return torch.where(holding[:, None], self.env.tcp_pos_des, bowed)

    def lining_up(self, goal: torch.Tensor) -> torch.Tensor:
        """(W,) bool: an operator whose hovers are off (operator noise) is more than LINE_UP (m)
        sideways of the descent's goal. The nominal expert never lines up, whatever the state,
        so its demonstrations stay as they were."""
        off = (goal[:, :2] - self.env.tcp_pos[:, :2]).norm(dim=-1) > LINE_UP
        return off & self._corrects

    def line_up(self, goal: torch.Tensor) -> torch.Tensor:
        """(W, 3) a descent's goal, held at the TCP's height until the TCP is above it: a hover
        left off to the side (operator noise) is corrected sideways before going down, so the
        open jaw never sweeps into the object."""
        held = torch.cat([goal[:, :2], self.env.tcp_pos[:, 2:]], dim=1)
        return torch.where(self.lining_up(goal)[:, None], held, goal)

    def act(self) -> torch.Tensor:
        env = self.env
        way = self._plan()
        # In place, like all of the expert's state, so that act() is graph-safe (core.graphs).
        self.timer.copy_(torch.where(way.reached, torch.zeros_like(self.timer), self.timer + 1))
        self.phase.copy_(torch.where(way.reached, way.next, self.phase))
        # Deltas are taken from the commanded pose, like a teleoperator moving a target marker:
        # stepping from the lagging measured pose would wind the command up and overshoot.
        delta = way.goal - env.tcp_pos_des
        limit = (way.speed * self.speed / env.control_hz)[:, None]
        dpos = delta * (limit / delta.norm(dim=-1, keepdim=True).clamp_min(1e-9)).clamp(max=1.0)
        # The operator watches the world, so a miscalibrated arm's frame is corrected by sight.
        dpos = env.robot_delta(dpos)
        drot = log_map(_down_mat(way.yaw, self._home) @ env.tcp_mat_des.transpose(1, 2))
        act = torch.cat([dpos, drot], dim=1) + self._noise()
        return torch.cat([act, way.grip[:, None]], dim=1)
