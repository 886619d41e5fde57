"""Pick and place (the `stack` and `place` tasks): grasp the box, carry it over the target,
lower it onto it and let go; done when it rests there, released."""

from __future__ import annotations

import math

import torch

from sim.kinds.record import SPEED, TaskKind, Waypoint

CRUISE_Z = 0.14
"""TCP height (m) for transport over the table."""
FINE_SPEED = 0.12
"""Nominal speed (m/s) near contact."""
TOL = (0.01, 0.004, math.inf, 0.02, 0.012, 0.004, math.inf, 0.0)
"""Per phase: distance (m) to the waypoint that counts as reached (the gripper phases, 2 and 6,
wait on the jaw alone)."""
CLOSE_PHASE, OPEN_PHASE = 2, 6
TRANSIT_PHASE = 4
"""The move to above the place point."""
GRIPPED_MARGIN = 0.002
"""The close phase ends when the jaw opening is within this (m) of the object's width: the pads
touch it. Every gripper phase change hangs on the finger opening, which the policy observes,
never on a hidden timer, so a policy that replans mid-chunk sees when to move on."""
RELEASED_MARGIN = 0.01
"""The open phase ends when the jaw is this much (m) wider than the object: released, by the
task's own success test."""
TIMEOUT = (60, 30, 30, 30, 60, 30, 30, 10**6)
"""Per phase: control steps after which the expert moves on regardless."""
PLACE_LIFT = 0.004
"""Release height (m) above the place height, so the object drops rather than being pressed."""
ON_TARGET = 0.01
"""The object's centre is within this height (m) of the place height: on the target."""


class PickPlacePlanner:
    """Phases: 0 above object, 1 descend, 2 close, 3 lift, 4 above target, 5 lower, 6 open, 7 up."""

    def __init__(self, expert):
        env = expert.env
        f32 = {"device": env.device, "dtype": torch.float32}
        self.expert = expert
        self._release = torch.tensor([0.0, 0.0, PLACE_LIFT], **f32)
        self._tol = torch.tensor(TOL, **f32)
        self._width = 2 * max(env.task.object_half[:2])
        self._timeout = torch.tensor(TIMEOUT, device=env.device)

    def __call__(self) -> Waypoint:
        ex = self.expert
        env, ph = ex.env, ex.phase
        obj, tcp = ex.object_pos(), env.tcp_pos
        grasp = obj + ex.grasp_off
        target = env.target_pos.expand_as(obj).clone()
        target[:, :2] += ex.place_off
        cruise = torch.full_like(obj[:, 2], CRUISE_Z) + ex.approach_dz + ex.cruise_dz
        hover = grasp + ex.hover
        above = target[:, :2] + ex.place_hover
        goal = torch.stack(
            [
                torch.stack([hover[:, 0], hover[:, 1], hover[:, 2] + 0.08 + ex.approach_dz], 1),
                ex.line_up(grasp),
                grasp,
                torch.stack([tcp[:, 0], tcp[:, 1], cruise], 1),
                ex.transit_goal(torch.stack([above[:, 0], above[:, 1], cruise], 1)),
                ex.line_up(target + self._release),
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
        timeout = self._timeout[last] + torch.where(ph == TRANSIT_PHASE, ex.pause, 0)
        reached = ((dist < self._tol[last]) & gripper_ready) | (ex.timer >= timeout)
        reached &= (ph < 7) & ((ph != TRANSIT_PHASE) | (ex.timer >= ex.pause))
        grip = ((ph >= 2) & (ph <= 5)).float()
        fine = ((ph == 1) | (ph == 5)) & ~ex.lining_up(goal)
        speed = torch.where(fine, FINE_SPEED, SPEED)
        return Waypoint(goal, grip, speed, ex.grip_yaw, reached, ph + 1)


def placed(env) -> torch.Tensor:
    """(W,) bool: the object rests on the target, within its radius, and the jaw has let go."""
    t = env.task
    on_target = (env.object_pos[:, 2] - t.place_z).abs() < ON_TARGET
    released = env.finger_opening > 2 * max(t.object_half[:2]) + RELEASED_MARGIN
    return env.rests_at_target & on_target & released


PICK_PLACE = TaskKind("pick_place", TRANSIT_PHASE, PickPlacePlanner, placed)
