"""The batched Panda tabletop environment: W worlds, end-effector delta actions, physical success.

Observation (W, OBS_DIM), float32, one row per world, in this order (OBS_LAYOUT):
    joint_pos (7)       arm joint angles, rad
    finger_opening (1)  jaw opening, m (0 closed .. 0.08 open)
    tcp_pos (3)         TCP position, m (world frame; table top z = 0)
    tcp_rot6d (6)       TCP orientation, first two columns of its rotation matrix
    object_pos (3)      object centre, m (optionally with perception noise)
    object_rot6d (6)    object orientation, as above
    target_pos (3)      the task's target (block, pad or goal zone) centre, m
    tcp_pos_cmd (3)     the commanded TCP position the deltas move (m): the servos lag it
    gripper_cmd (1)     the last gripper command (1 closed, 0 open)

Action (W, 7): TCP position delta (3, m, world frame), TCP rotation delta (3, axis-angle, rad,
world frame), gripper command (1): above 0.5 closes the jaw, else opens it, so a learned policy's
soft output never leaves the cube half-gripped. The deltas move a desired TCP
pose (set to the measured one at reset); each control period (20 Hz default) damped-least-squares
differential IK on MuJoCo Warp's TCP Jacobian turns the gap between desired and measured pose
into joint position targets within the joint limits, so servo lag does not bend the path.

Frames (optional, `cameras=("front", "wrist")`): `images()` (W, n_cam, S, S, 3) uint8, rgb, of
the state after the last reset or step, rendered on the physics' device. `front` is fixed and
sees the whole workspace, the targets and the arm; `wrist` rides on the hand and looks down
along the gripper.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from core import graphs
from core.graphs import Replayed
from core.workspace import check_conditions
from sim.difficulty import MAX_CALIBRATION_YAW
from sim.kinds import task_kind
from sim.model import ARM_JOINTS, FINGER_OPEN, HOME_QPOS, TIMESTEP, compile_xml, scene_xml
from sim.physics import make_physics
from sim.render import check_cameras
from sim.rotations import exp_map, log_map, mat_to_rot6d, quat_to_mat, rot_z, yaw_quat
from sim.tasks import Task, get_task

OBS_LAYOUT = (
    ("joint_pos", 7),
    ("finger_opening", 1),
    ("tcp_pos", 3),
    ("tcp_rot6d", 6),
    ("object_pos", 3),
    ("object_rot6d", 6),
    ("target_pos", 3),
    ("tcp_pos_cmd", 3),
    ("gripper_cmd", 1),
)
OBS_DIM = sum(n for _, n in OBS_LAYOUT)
_FIELD_UNIT = {
    "joint_pos": "rad",
    "finger_opening": "m",
    "tcp_pos": "m",
    "tcp_rot6d": "1",
    "object_pos": "m",
    "object_rot6d": "1",
    "target_pos": "m",
    "tcp_pos_cmd": "m",
    "gripper_cmd": "cmd",
}
OBS_UNITS = tuple(_FIELD_UNIT[name] for name, n in OBS_LAYOUT for _ in range(n))
"""(OBS_DIM,) the physical unit of every observation dimension ('1': unitless)."""
ACTION_DIM = 7
ACTION_UNITS = ("m/step",) * 3 + ("rad/step",) * 3 + ("cmd",)
"""(ACTION_DIM,) the unit of every action dimension."""
ROTATION_ACTIONS = (3, 4, 5)
"""The action's rotation-delta dimensions."""
MAX_DPOS = 0.03
"""Largest TCP translation per control step (m): 0.6 m/s at 20 Hz."""
MAX_DROT = 0.25
"""Largest TCP rotation per control step (rad)."""
FEEDBACK_GAIN = 0.3
"""Fraction of the desired-minus-measured TCP pose gap corrected per control period."""
MAX_LEAD = 0.05
"""How far (m) the desired TCP position may run ahead of the measured one (no wind-up on contact)."""
IK_DAMPING = 0.05
NULLSPACE_GAIN = 0.05
"""Pull toward the home posture in the Jacobian's null space, so the elbow does not wander."""
REST_SPEED = 0.05
"""An object slower than this (m/s) counts as at rest."""
SYNC_EVERY_CUDA = 8
"""Control steps between host reads of device flags on CUDA. A read waits for the GPU to drain
and then leaves it idle while the host launches the next step's few hundred kernels; without
reads the host runs ahead and the launches overlap the GPU's work. 8 is one action chunk."""


def make_model(task: Task):
    return compile_xml(scene_xml(task.name, task.fixtures, task.object_xml, task.object_qpos))


@dataclass(frozen=True)
class StepResult:
    obs: torch.Tensor
    """(W, OBS_DIM)"""
    success: torch.Tensor
    """(W,) bool, latched: the task's physical test held for its hold time."""
    truncated: torch.Tensor
    """(W,) bool: time-out without success."""

    @property
    def done(self) -> torch.Tensor:
        return self.success | self.truncated


class TabletopEnv:
    """W worlds of one task. `reset` places each world's object at its condition p (metres)."""

    def __init__(
        self,
        task: str | Task,
        nworld: int,
        device: str = "cpu",
        backend: str | None = None,
        control_hz: float = 20.0,
        sync_every: int | None = None,
        tcp_offset: float = 0.0,
        action_gain: float = 1.0,
        cameras: tuple[str, ...] = (),
        image_size: int = 64,
        success_radius: float | None = None,
        calibration_yaw: float = 0.0,
    ):
        """sync_every: control steps between host reads of the device (see `finished`);
        None: SYNC_EVERY_CUDA on CUDA, 1 (every step) on the CPU, where a read costs nothing.
        tcp_offset, action_gain: the embodiment. A robot whose TCP calibration is off by
        tcp_offset (m, along x) reports its TCP there; one with gain g moves g times each
        position delta. The default (0, 1) is the target robot; a pretrained base's source
        robot differs. cameras, image_size: the MJCF cameras rendered after every reset and step
        at image_size x image_size pixels (sim.render.IMAGE_SIZES bounds it); none by default,
        which renders nothing. success_radius: the largest xy distance (m) of the object from the
        target that the success test accepts (None: the task's own tolerance).
        calibration_yaw: the arm's position frame is turned by this yaw (rad) about its base,
        the world origin, against the world the object and target are perceived in, an error
        its own kinematics cannot see: a commanded delta d moves the TCP by R(yaw) d, and the
        TCP and its command are reported at R(-yaw) of where they are. A teleoperator corrects
        it by sight (sim.expert emits `robot_delta`s); a learner has to learn it as a function
        of where the object is, and copying a neighbouring condition's relative path misses by
        about yaw times the distance to that condition."""
        self.task = get_task(task) if isinstance(task, str) else task
        self.task_kind = task_kind(self.task.kind)
        if nworld < 1:
            raise ValueError(f"nworld: {nworld} must be >= 1")
        if sync_every is not None and sync_every < 1:
            raise ValueError(f"sync_every: {sync_every} must be >= 1 (or None for the default)")
        if not 0.2 < action_gain <= 5:
            raise ValueError(f"action_gain: {action_gain} must be in (0.2, 5]")
        if success_radius is not None and not (
            math.isfinite(success_radius) and success_radius > 0
        ):
            raise ValueError(f"success_radius: {success_radius} must be a finite number > 0 (m)")
        if not (math.isfinite(calibration_yaw) and abs(calibration_yaw) <= MAX_CALIBRATION_YAW):
            raise ValueError(
                f"calibration_yaw: {calibration_yaw} must be within +-{MAX_CALIBRATION_YAW} rad"
            )
        self.nworld, self.control_hz, self.action_gain = nworld, control_hz, action_gain
        self.success_radius = self.task.success_radius if success_radius is None else success_radius
        self.mjm = make_model(self.task)
        substeps = round(1.0 / (control_hz * TIMESTEP))
        # Checked before the physics is built, which costs seconds on Warp.
        self.cameras = check_cameras(self.mjm, cameras, image_size)
        self.image_size = image_size
        self.physics = make_physics(
            self.mjm, nworld, substeps, device, backend, self.cameras, image_size
        )
        self.device = self.physics.torch_device
        if sync_every is None:
            sync_every = SYNC_EVERY_CUDA if self.device.type == "cuda" else 1
        self.sync_every = sync_every
        self._nonfinite = torch.zeros((), dtype=torch.bool, device=self.device)
        self.max_steps = round(self.task.episode_s * control_hz)
        self.hold_steps = math.ceil(self.task.hold_s * control_hz)
        self._resolve_ids()
        z = torch.zeros(nworld, device=self.device)
        self.steps, self.hold = z.long(), z.long()
        self.success = z.bool()
        self._tcp_shift = torch.tensor([tcp_offset, 0.0, 0.0], device=self.device)
        # None when calibrated, so the calibrated robot's numerics are untouched by it.
        self._calibration = (
            rot_z(torch.tensor(calibration_yaw, device=self.device)) if calibration_yaw else None
        )
        self._obs_offset = torch.zeros(nworld, 3, device=self.device)
        self._obs_jitter = torch.zeros(nworld, self.max_steps, 3, device=self.device)
        self._world = torch.arange(nworld, device=self.device)
        self.tcp_pos_des = self.tcp_pos.clone()
        self.tcp_mat_des = self.tcp_mat.clone()
        self.q_cmd = self.arm_q.clone()
        self.gripper_cmd = torch.zeros(nworld, device=self.device)

    def _resolve_ids(self):
        m = self.mjm
        self._arm_q = torch.tensor(
            [m.jnt_qposadr[m.joint(j).id] for j in ARM_JOINTS], device=self.device
        )
        self._arm_v = torch.tensor(
            [m.jnt_dofadr[m.joint(j).id] for j in ARM_JOINTS], device=self.device
        )
        self._fingers = [m.jnt_qposadr[m.joint(f"finger_joint{i}").id] for i in (1, 2)]
        self._obj_q = m.jnt_qposadr[m.joint("object_free").id]
        self._obj_v = m.jnt_dofadr[m.joint("object_free").id]
        self._tcp = m.site("tcp").id
        f32 = {"device": self.device, "dtype": torch.float32}
        self._q_lo = torch.tensor([m.jnt_range[m.joint(j).id][0] for j in ARM_JOINTS], **f32)
        self._q_hi = torch.tensor([m.jnt_range[m.joint(j).id][1] for j in ARM_JOINTS], **f32)
        self._q_home = torch.tensor(HOME_QPOS, **f32)
        t = self.task
        self.target_pos = torch.tensor([*t.target, t.place_z], **f32)

    # --- state views (float32 copies; the expert reads the true state) -----------------------
    @property
    def tcp_pos(self) -> torch.Tensor:
        return self.physics.site_xpos[:, self._tcp].float()

    @property
    def tcp_mat(self) -> torch.Tensor:
        return self.physics.site_xmat[:, self._tcp].reshape(-1, 3, 3).float()

    @property
    def object_pos(self) -> torch.Tensor:
        return self.physics.qpos[:, self._obj_q : self._obj_q + 3].float()

    @property
    def perceived_object_pos(self) -> torch.Tensor:
        """(W, 3) the object position as the observation reports it (with perception noise)."""
        return self.object_pos + self._obs_offset + self._perceived_jitter()

    @property
    def object_mat(self) -> torch.Tensor:
        return quat_to_mat(self.physics.qpos[:, self._obj_q + 3 : self._obj_q + 7].float())

    @property
    def object_speed(self) -> torch.Tensor:
        return self.physics.qvel[:, self._obj_v : self._obj_v + 3].float().norm(dim=-1)

    @property
    def finger_opening(self) -> torch.Tensor:
        q = self.physics.qpos
        return (q[:, self._fingers[0]] + q[:, self._fingers[1]]).float()

    @property
    def arm_q(self) -> torch.Tensor:
        return self.physics.qpos[:, self._arm_q].float()

    def images(self) -> torch.Tensor:
        """(W, n_cam, S, S, 3) uint8 frames of the current state, camera order as `cameras`. A
        view the next step overwrites: copy what must outlive it."""
        if self.physics.images is None:
            raise ValueError("cameras: this env renders no cameras; pass e.g. cameras=('front',)")
        return self.physics.images

    # --- reset / step ------------------------------------------------------------------------
    def reset(
        self, conditions, world_ids=None, obs_noise=0.0, obs_jitter=0.0, seeds=0
    ) -> torch.Tensor:
        """Places the object at `conditions` (M, d) metres in worlds `world_ids` (all if None).

        Perception noise on the reported object position: a per-episode offset of std
        `obs_noise` and a per-step jitter of std `obs_jitter` (m, one value or (M,) each), drawn
        from each episode's own seed (one or (M,)), so an episode's noise does not depend on
        which others share the batch."""
        ids = (
            torch.arange(self.nworld, device=self.device)
            if world_ids is None
            else torch.as_tensor(world_ids, device=self.device).long().flatten()
        )
        p = check_conditions(np.asarray(conditions, dtype=np.float64))
        if p.shape[0] != ids.numel():
            raise ValueError(f"conditions: {p.shape[0]} rows for {ids.numel()} world(s)")
        p_t = torch.as_tensor(p, device=self.device)
        yaw = (
            p_t[:, 2]
            if p.shape[1] == 3
            else torch.zeros(len(p_t), device=self.device, dtype=p_t.dtype)
        )
        obj = torch.cat(
            [
                p_t[:, :2],
                torch.full_like(yaw[:, None], self.task.object_half[2] + 5e-4),
                yaw_quat(yaw),
            ],
            dim=1,
        )
        arm = torch.tensor(
            [*HOME_QPOS, FINGER_OPEN, FINGER_OPEN], device=self.device, dtype=obj.dtype
        )
        self.physics.reset(ids, torch.cat([arm.expand(len(ids), -1), obj], dim=1))
        if world_ids is None:  # a new rollout: a NaN latched by an aborted one is not its own
            self._nonfinite.zero_()
        self.steps[ids], self.hold[ids], self.success[ids] = 0, 0, False
        self.tcp_pos_des[ids] = self.tcp_pos[ids]
        self.tcp_mat_des[ids] = self.tcp_mat[ids]
        self.q_cmd[ids] = self.arm_q[ids]
        self.gripper_cmd[ids] = 0.0
        self._perceive(ids, obs_noise, obs_jitter, seeds)
        return self.observe()

    def _perceive(self, ids: torch.Tensor, obs_noise, obs_jitter, seeds) -> None:
        m, t = ids.numel(), self.max_steps
        scale = np.stack(
            [np.broadcast_to(np.asarray(x, float), (m,)) for x in (obs_noise, obs_jitter)], 1
        )
        if not (np.isfinite(scale).all() and (scale >= 0).all()):
            raise ValueError("obs_noise/obs_jitter: every std must be a finite number >= 0 (m)")
        if not scale.any():
            self._obs_offset[ids], self._obs_jitter[ids] = 0.0, 0.0
            return
        seeds = np.broadcast_to(np.asarray(seeds, dtype=np.int64), (m,))
        draws = np.stack(
            [np.random.default_rng([int(s), 7]).standard_normal(3 + 3 * t) for s in seeds]
        )
        noise = torch.as_tensor(draws, dtype=torch.float32, device=self.device)
        scale = torch.as_tensor(scale, dtype=torch.float32, device=self.device)
        self._obs_offset[ids] = noise[:, :3] * scale[:, :1]
        self._obs_jitter[ids] = noise[:, 3:].reshape(m, t, 3) * scale[:, 1:, None]

    def observe(self) -> torch.Tensor:
        """(W, OBS_DIM) float32, see OBS_LAYOUT."""
        w = self.nworld
        return torch.cat(
            [
                self.arm_q,
                self.finger_opening[:, None],
                self._robot_frame(self.tcp_pos) + self._tcp_shift,
                mat_to_rot6d(self.tcp_mat),
                self.perceived_object_pos,
                mat_to_rot6d(self.object_mat),
                self.target_pos.expand(w, 3),
                self._robot_frame(self.tcp_pos_des) + self._tcp_shift,
                self.gripper_cmd[:, None],
            ],
            dim=1,
        )

    def _robot_frame(self, p: torch.Tensor) -> torch.Tensor:
        """(W, 3) world positions as the arm's own kinematics report them (calibration_yaw)."""
        return p if self._calibration is None else p @ self._calibration

    def robot_delta(self, d: torch.Tensor) -> torch.Tensor:
        """(W, 3) the commanded position delta that moves the TCP by the world delta d."""
        return self._robot_frame(d)

    def _perceived_jitter(self) -> torch.Tensor:
        """(W, 3) this step's jitter, indexed on the device so a captured step replays it."""
        return self._obs_jitter[self._world, self.steps.clamp(max=self.max_steps - 1)]

    def _check_actions(self, actions) -> torch.Tensor:
        a = torch.as_tensor(actions, device=self.device)
        if a.shape != (self.nworld, ACTION_DIM):
            raise ValueError(
                f"actions: shape {tuple(a.shape)} is not ({self.nworld}, {ACTION_DIM})"
            )
        if not a.is_floating_point():
            raise ValueError(f"actions: dtype {a.dtype} is not floating point")
        # Latched on the device and read at the next sync point (every step when sync_every = 1,
        # so then a NaN never reaches the physics).
        self._nonfinite |= ~torch.isfinite(a).all()
        if self.sync_every == 1:
            self._raise_on_nonfinite()
        return a.float()

    def _raise_on_nonfinite(self) -> None:
        if bool(self._nonfinite):
            self._nonfinite.zero_()
            raise ValueError(
                "actions: contains NaN or inf; every action must be finite (check the policy)"
            )

    def finished(self, done: torch.Tensor, t: int) -> bool:
        """Whether every world is done (done: (W,) bool) after control step t, counted from 0.

        Reads the device only every `sync_every` steps, answering False in between, and raises
        there if a non-finite action was given since the last read. Worlds step on for at most
        sync_every - 1 steps after the last one is done, which changes no recorded result:
        success is latched and a done world is no longer recorded (only an overflow in those
        extra steps would still be reported by `check`)."""
        if (t + 1) % self.sync_every:
            return False
        self._raise_on_nonfinite()
        return bool(done.all())

    def _ik(self, a: torch.Tensor) -> torch.Tensor:
        """Joint targets (W, 7) by damped least squares: the action's delta is fed forward onto
        the previous joint target, and a fraction of the gap between the desired and measured TCP
        pose is fed back. Feeding back the whole gap each period oscillates: the servos lag by
        about one period (their kv / kp is ~60 ms)."""
        dpos = (self.action_gain * a[:, :3]).clamp(-MAX_DPOS, MAX_DPOS)
        if self._calibration is not None:
            dpos = dpos @ self._calibration.T
        drot = a[:, 3:6]
        drot = drot * (MAX_DROT / drot.norm(dim=-1, keepdim=True).clamp_min(MAX_DROT))
        pos = self.tcp_pos
        # State is updated in place throughout the step, so a captured graph of it (ControlStep)
        # reads and writes the same tensors on every replay.
        self.tcp_pos_des.copy_(pos + (self.tcp_pos_des + dpos - pos).clamp(-MAX_LEAD, MAX_LEAD))
        self.tcp_mat_des.copy_(exp_map(drot) @ self.tcp_mat_des)
        rot_err = log_map(self.tcp_mat_des @ self.tcp_mat.transpose(1, 2))
        gap = torch.cat([self.tcp_pos_des - pos, rot_err], dim=1)
        err = (torch.cat([dpos, drot], dim=1) + FEEDBACK_GAIN * gap)[:, :, None]
        jac = torch.cat([self.physics.jacp, self.physics.jacr], dim=1)[:, :, self._arm_v].float()
        eye6 = torch.eye(6, device=self.device).expand(len(jac), 6, 6)
        # solve_ex: the damped matrix is positive definite, and skipping solve's error check
        # spares a host synchronisation per control step on CUDA.
        pinv = (
            jac.transpose(1, 2)
            @ torch.linalg.solve_ex(jac @ jac.transpose(1, 2) + IK_DAMPING**2 * eye6, eye6)[0]
        )
        null = torch.eye(7, device=self.device) - pinv @ jac
        pull = NULLSPACE_GAIN * (self._q_home - self.arm_q)
        dq = (pinv @ err + null @ pull[:, :, None]).squeeze(-1)
        self.q_cmd.copy_(torch.minimum(torch.maximum(self.q_cmd + dq, self._q_lo), self._q_hi))
        return self.q_cmd

    def step(self, actions) -> StepResult:
        """Applies (W, 7) actions for one control period and returns the new observation. A
        non-finite action raises here when sync_every = 1 (the CPU default), else at the next
        `finished` read or `check`."""
        self.apply(actions)
        self.physics.step(self.success)
        return StepResult(*self.settle())

    def apply(self, actions) -> torch.Tensor:
        """The control before the physics: (W, 7) actions through the IK into the servo targets.
        Returns the actions as float32."""
        a = self._check_actions(actions)
        ctrl = self.physics.ctrl
        ctrl[:, :7] = self._ik(a).to(ctrl.dtype)
        self.gripper_cmd.copy_((a[:, 6] > 0.5).float())
        ctrl[:, 7] = (FINGER_OPEN * (1.0 - self.gripper_cmd)).to(ctrl.dtype)
        return a

    def settle(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """After the physics: the task's test, the step count, the observation. Returns the
        fields of StepResult: obs (W, OBS_DIM), success (W,), truncated (W,)."""
        ok = self.task_kind.success(self)
        self.hold.copy_(torch.where(ok, self.hold + 1, torch.zeros_like(self.hold)))
        self.success |= self.hold >= self.hold_steps
        self.steps += 1
        truncated = (self.steps >= self.max_steps) & ~self.success
        return self.observe(), self.success.clone(), truncated

    @property
    def rests_at_target(self) -> torch.Tensor:
        """(W,) bool: the object at rest within the success radius (xy) of the target, where every
        task kind's success test starts."""
        near = (self.object_pos[:, :2] - self.target_pos[:2]).norm(dim=-1) < self.success_radius
        return near & (self.object_speed < REST_SPEED)

    def check(self) -> None:
        """End of a rollout: raises on a non-finite action not yet reported, or on contacts or
        constraint rows the physics dropped."""
        self._raise_on_nonfinite()
        self.physics.check_overflow()


class ControlStep:
    """One control period of `env` under act() -> (W, 7) actions: the policy or expert and the IK
    before the physics, the task's test and the observation after.

    On CUDA (graph true; None: core.graphs.CONTROL_GRAPH) each side is one captured torch graph
    (core.graphs.Replayed) around the physics' own Warp graph, so a control step costs three graph
    launches instead of some 350 kernel launches. act must then be graph-safe too: in-place
    state, no host reads (the scripted expert is; a policy's chunk goes in through a tensor that
    act returns). env.sync_every = 1 reads the device inside `apply`, so it runs eagerly."""

    def __init__(
        self, env: TabletopEnv, act: Callable[[], torch.Tensor], graph: bool | None = None
    ):
        graph = (graphs.CONTROL_GRAPH if graph is None else graph) and env.sync_every > 1
        self.env = env
        self._before = Replayed(lambda: env.apply(act()), env.device, graph)
        self._after = Replayed(env.settle, env.device, graph)

    @property
    def captured(self) -> bool:
        return self._before.captured and self._after.captured

    def __call__(self) -> tuple[torch.Tensor, StepResult]:
        """Steps every world once; returns the actions applied (W, 7) and the StepResult. On
        CUDA these are overwritten by the next call: copy what must outlive it."""
        a = self._before()
        self.env.physics.step(self.env.success)
        return a, StepResult(*self._after())
