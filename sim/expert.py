"""The scripted expert, the teleoperator stand-in: a batched end-effector state machine.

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
The Difficulty record itself is sim.difficulty's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
import torch

from sim.difficulty import PLAIN, Difficulty
from sim.env import TabletopEnv
from sim.rotations import log_map, rot_z

CRUISE_Z = 0.14
"""TCP height (m) for transport over the table."""
SPEED = 0.25
"""Nominal cruise speed (m/s)."""
FINE_SPEED = 0.12
"""Nominal speed (m/s) near contact."""
PUSH_SPEED = 0.1
"""Nominal speed (m/s) while pushing: slow enough that the object does not slide on."""
PUSH_Z = 0.013
"""TCP height (m) while pushing: the pads meet the object below its centre, so it does not tip."""
PUSH_STANDOFF = 0.035
"""How far (m) behind the object's face the push starts."""
PUSH_DONE = 0.015
"""The push has arrived when the object is this close (m) to its goal."""
PUSH_LINE = 0.012
"""The TCP is on the push line (or above the way down) within this distance (m) sideways."""
PUSH_LOW = 0.02
"""The TCP is down at the table within this height (m) above the push height."""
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
    return Demonstrator(**{k: np.asarray(v, dtype=np.float64) for k, v in out.items()})


HOME_DOWN = ((0.0, 1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0))
"""The home TCP orientation: pointing down."""
PICK_PLACE_TOL = (0.01, 0.004, math.inf, 0.02, 0.012, 0.004, math.inf, 0.0)
"""Per pick-and-place phase: distance (m) to the waypoint that counts as reached (the gripper
phases, 2 and 6, wait on the jaw alone)."""
CLOSE_PHASE, OPEN_PHASE = 2, 6
GRIPPED_MARGIN = 0.002
"""The close phase ends when the jaw opening is within this (m) of the object's width: the pads
touch it. Every gripper phase change hangs on the finger opening, which the policy observes,
never on a hidden timer, so a policy that replans mid-chunk sees when to move on."""
RELEASED_MARGIN = 0.01
"""The open phase ends when the jaw is this much (m) wider than the object: released, by the
task's own success test."""
PICK_PLACE_TIMEOUT = (60, 30, 30, 30, 60, 30, 30, 10**6)
"""Per phase: control steps after which the expert moves on regardless."""
TRANSIT_PHASE = {"pick_place": 4, "push": 0}
"""The free-space move the strategies' routes bow and a pause holds: to above the place point,
or to above the push's stand-off point."""
PLACE_LIFT = 0.004
"""Release height (m) above the place height, so the object drops rather than being pressed."""


def _down_mat(yaw: torch.Tensor, home: torch.Tensor) -> torch.Tensor:
    """(W,) -> (W, 3, 3): the home TCP orientation `home` (3, 3) turned by yaw about z."""
    return rot_z(yaw) @ home


def _wrap_quarter(yaw: torch.Tensor) -> torch.Tensor:
    """Nearest equivalent yaw in [-pi/4, pi/4): the jaw and the box are symmetric under pi/2 turns."""
    return torch.remainder(yaw + math.pi / 4, math.pi / 2) - math.pi / 4


class ScriptedExpert:
    """Batched state machine for every world of `env`; `act()` returns (W, 7) actions."""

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
        self.route = torch.as_tensor(demo.route, **f64)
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
        self.grip_yaw = torch.where(torch.isnan(wrap), _wrap_quarter(yaw), window)
        # Constants live on the device from here: a torch.tensor(...) built on CUDA inside act()
        # is a host-to-device copy that waits for the GPU, several per control step.
        t = env.task
        f32 = {"device": dev, "dtype": torch.float32}
        self._home = torch.tensor(HOME_DOWN, **f32)
        self._release = torch.tensor([0.0, 0.0, PLACE_LIFT], **f32)
        self._tol = torch.tensor(PICK_PLACE_TOL, **f32)
        self._width = 2 * max(t.object_half[:2])
        self._timeout = torch.tensor(PICK_PLACE_TIMEOUT, device=dev)
        self._transit = TRANSIT_PHASE[t.kind]

    def _object_yaw(self) -> torch.Tensor:
        r = self.env.object_mat
        return torch.atan2(r[:, 1, 0], r[:, 0, 0])

    def _object_pos(self) -> torch.Tensor:
        return self.env.perceived_object_pos if self.perceives else self.env.object_pos

    def _noise(self) -> torch.Tensor:
        """(W, 6) AR(1) step noise with the stated stationary std (already scaled by sigma)."""
        eps = self._eps.index_select(1, self.t.clamp(max=self._eps.shape[1] - 1)).squeeze(1)
        self.t += 1
        self.ar.copy_(AR_RHO * self.ar + math.sqrt(1 - AR_RHO**2) * eps)
        return self.ar

    def _transit_goal(self, goal: torch.Tensor) -> torch.Tensor:
        """(W, 3) the transit waypoint `goal` moved sideways by the strategy's bow, which fades
        within TRANSIT_BOW_RANGE of it; while a pause lasts, the commanded pose itself."""
        to = goal[:, :2] - self.env.tcp_pos[:, :2]
        dist = to.norm(dim=-1, keepdim=True)
        side = torch.stack([-to[:, 1], to[:, 0]], dim=-1) / dist.clamp_min(1e-6)
        bow = self.route[:, None] * (dist / TRANSIT_BOW_RANGE).clamp(max=1.0)
        bowed = torch.cat([goal[:, :2] + side * bow, goal[:, 2:]], dim=1)
        holding = (self.phase == self._transit) & (self.timer < self.pause)
        return torch.where(holding[:, None], self.env.tcp_pos_des, bowed)

    def _lining_up(self, goal: torch.Tensor) -> torch.Tensor:
        """(W,) bool: an operator whose hovers are off (operator noise) is more than LINE_UP (m)
        sideways of the descent's goal. The nominal expert never lines up, whatever the state,
        so its demonstrations stay as they were."""
        off = (goal[:, :2] - self.env.tcp_pos[:, :2]).norm(dim=-1) > LINE_UP
        return off & self._corrects

    def _line_up(self, goal: torch.Tensor) -> torch.Tensor:
        """(W, 3) a descent's goal, held at the TCP's height until the TCP is above it: a hover
        left off to the side (operator noise) is corrected sideways before going down, so the
        open jaw never sweeps into the object."""
        held = torch.cat([goal[:, :2], self.env.tcp_pos[:, 2:]], dim=1)
        return torch.where(self._lining_up(goal)[:, None], held, goal)

    def act(self) -> torch.Tensor:
        env = self.env
        if env.task.kind == "push":
            goal, grip, speed, yaw, reached, nxt = self._push_waypoint()
        else:
            goal, grip, speed, yaw, reached = self._pick_place_waypoint()
            nxt = self.phase + 1
        # In place, like all of the expert's state, so that act() is graph-safe (core.graphs).
        self.timer.copy_(torch.where(reached, torch.zeros_like(self.timer), self.timer + 1))
        self.phase.copy_(torch.where(reached, nxt, self.phase))
        # Deltas are taken from the commanded pose, like a teleoperator moving a target marker:
        # stepping from the lagging measured pose would wind the command up and overshoot.
        delta = goal - env.tcp_pos_des
        limit = (speed * self.speed / env.control_hz)[:, None]
        dpos = delta * (limit / delta.norm(dim=-1, keepdim=True).clamp_min(1e-9)).clamp(max=1.0)
        # The operator watches the world, so a miscalibrated arm's frame is corrected by sight.
        dpos = env.robot_delta(dpos)
        drot = log_map(_down_mat(yaw, self._home) @ env.tcp_mat_des.transpose(1, 2))
        act = torch.cat([dpos, drot], dim=1) + self._noise()
        return torch.cat([act, grip[:, None]], dim=1)

    def _pick_place_waypoint(self):
        """Phases: 0 above object, 1 descend, 2 close, 3 lift, 4 above target, 5 lower, 6 open, 7 up."""
        env, ph = self.env, self.phase
        obj, tcp = self._object_pos(), env.tcp_pos
        grasp = obj + self.grasp_off
        target = env.target_pos.expand_as(obj).clone()
        target[:, :2] += self.place_off
        cruise = torch.full_like(obj[:, 2], CRUISE_Z) + self.approach_dz + self.cruise_dz
        hover = grasp + self.hover
        above = target[:, :2] + self.place_hover
        goal = torch.stack(
            [
                torch.stack([hover[:, 0], hover[:, 1], hover[:, 2] + 0.08 + self.approach_dz], 1),
                self._line_up(grasp),
                grasp,
                torch.stack([tcp[:, 0], tcp[:, 1], cruise], 1),
                self._transit_goal(torch.stack([above[:, 0], above[:, 1], cruise], 1)),
                self._line_up(target + self._release),
                tcp,
                torch.stack([tcp[:, 0], tcp[:, 1], cruise], 1),
            ],
            dim=1,
        )[torch.arange(env.nworld, device=env.device), ph.clamp(max=7)]
        dist = (goal - tcp).norm(dim=-1)
        last = ph.clamp(max=7)
        opening = env.finger_opening
        gripper_ready = torch.where(
            ph == CLOSE_PHASE,
            opening < self._width + GRIPPED_MARGIN,
            (ph != OPEN_PHASE) | (opening > self._width + RELEASED_MARGIN),
        )
        timeout = self._timeout[last] + torch.where(ph == self._transit, self.pause, 0)
        reached = ((dist < self._tol[last]) & gripper_ready) | (self.timer >= timeout)
        reached &= (ph < 7) & ((ph != self._transit) | (self.timer >= self.pause))
        grip = ((ph >= 2) & (ph <= 5)).float()
        fine = ((ph == 1) | (ph == 5)) & ~self._lining_up(goal)
        speed = torch.where(fine, FINE_SPEED, SPEED)
        return goal, grip, speed, self.grip_yaw, reached

    def _push_waypoint(self):
        """The push as a function of the state alone, so that a policy that sees the state sees
        the phase: with u the unit direction from the object to the goal, the TCP is `down`
        within PUSH_LOW of the push height, and `behind` the object when it stands on the line
        through the object along u (sideways within PUSH_LINE) on the far side from the goal.
        Phases, by precedence: 3 retreat straight up (the object is within PUSH_DONE of the
        goal); 2 push along u (down and behind); 4 lift straight up (down, not behind: the push
        went off line, so start over from above); 1 descend to the stand-off point (above the
        way from the hover to it); 0 transit to the hover above the stand-off point. The push
        direction follows the object, nothing is latched, and there is no retry count or
        time-out: a push that drifts off line lifts and comes again."""
        env, ph = self.env, self.phase
        obj, tcp = self._object_pos(), env.tcp_pos
        half = env.task.object_half[0]
        goal_xy = env.target_pos[:2] + self.place_off
        to_goal = goal_xy - obj[:, :2]
        dist_goal = to_goal.norm(dim=-1)
        direction = to_goal / dist_goal[:, None].clamp_min(1e-6)
        standoff = obj[:, :2] - direction * (half + PUSH_STANDOFF)
        contact = obj[:, :2] - direction * (half + 0.006)
        push_to = contact + direction * dist_goal[:, None].clamp(max=0.03)
        z_push = torch.full_like(obj[:, 2], PUSH_Z) + self.grasp_off[:, 2]
        z_high = torch.full_like(obj[:, 2], 0.10) + self.approach_dz + self.cruise_dz
        hover = standoff + self.hover[:, :2]
        rel = tcp[:, :2] - obj[:, :2]
        along = (rel * direction).sum(-1)
        side = rel[:, 0] * direction[:, 1] - rel[:, 1] * direction[:, 0]
        down = tcp[:, 2] < z_push + PUSH_LOW
        behind = (
            (along < -half) & (along > -(half + PUSH_STANDOFF + 0.01)) & (side.abs() < PUSH_LINE)
        )
        # Above the way down: within PUSH_LINE of the segment from the hover to the stand-off.
        seg = standoff - hover
        s = ((tcp[:, :2] - hover) * seg).sum(-1) / (seg * seg).sum(-1).clamp_min(1e-12)
        nearest = hover + seg * s.clamp(0, 1)[:, None]
        above = (tcp[:, :2] - nearest).norm(dim=-1) < PUSH_LINE
        holding = (ph == self._transit) & (self.timer < self.pause)
        nxt = torch.where(
            dist_goal < PUSH_DONE, 3,
            torch.where(down & behind, 2, torch.where(down, 4, torch.where(above & ~holding, 1, 0))),
        )  # fmt: skip
        up = torch.cat([tcp[:, :2], z_high[:, None]], 1)
        goal = torch.stack(
            [
                self._transit_goal(torch.cat([hover, (z_high + self.hover[:, 2])[:, None]], 1)),
                self._line_up(torch.cat([standoff, z_push[:, None]], 1)),
                torch.cat([push_to, z_push[:, None]], 1),
                up,
                up,
            ],
            dim=1,
        )[torch.arange(env.nworld, device=env.device), nxt]
        # The timer counts the steps spent in one phase (a pause holds the transit's first ones).
        reached = nxt != ph
        # The jaw's wide face (along the finger slide axis) must face the push direction.
        yaw = _wrap_quarter(torch.atan2(-direction[:, 0], direction[:, 1]))
        speed = torch.where(nxt == 2, PUSH_SPEED, SPEED)
        return goal, torch.ones_like(dist_goal), speed, yaw, reached, nxt
