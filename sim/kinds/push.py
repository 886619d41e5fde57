"""Push (the `push` task): slide the box along the table into the goal zone; done when it rests
there."""

from __future__ import annotations

import torch

from sim.kinds.record import SPEED, TaskKind, Waypoint, wrap_quarter

PUSH_SPEED = 0.1
"""Nominal speed (m/s) while pushing: slow enough that the object does not slide on."""
PUSH_Z = 0.013
"""TCP height (m) while pushing: the pads meet the object below its centre, so it does not tip."""
STANDOFF = 0.035
"""How far (m) behind the object's face the push starts."""
DONE = 0.015
"""The push has arrived when the object is this close (m) to its goal."""
LINE = 0.012
"""The TCP is on the push line (or above the way down) within this distance (m) sideways."""
LOW = 0.02
"""The TCP is down at the table within this height (m) above the push height."""
TRANSIT_PHASE = 0
"""The move to above the push's stand-off point."""


class PushPlanner:
    """The push as a function of the state alone, so that a policy that sees the state sees
    the phase: with u the unit direction from the object to the goal, the TCP is `down`
    within LOW of the push height, and `behind` the object when it stands on the line
    through the object along u (sideways within LINE) on the far side from the goal.
    Phases, by precedence: 3 retreat straight up (the object is within DONE of the
    goal); 2 push along u (down and behind); 4 lift straight up (down, not behind: the push
    went off line, so start over from above); 1 descend to the stand-off point (above the
    way from the hover to it); 0 transit to the hover above the stand-off point. The push
    direction follows the object, nothing is latched, and there is no retry count or
    time-out: a push that drifts off line lifts and comes again."""

    def __init__(self, expert):
        self.expert = expert

    def __call__(self) -> Waypoint:
        ex = self.expert
        env, ph = ex.env, ex.phase
        obj, tcp = ex.object_pos(), env.tcp_pos
        half = env.task.object_half[0]
        goal_xy = env.target_pos[:2] + ex.place_off
        to_goal = goal_xy - obj[:, :2]
        dist_goal = to_goal.norm(dim=-1)
        direction = to_goal / dist_goal[:, None].clamp_min(1e-6)
        standoff = obj[:, :2] - direction * (half + STANDOFF)
        contact = obj[:, :2] - direction * (half + 0.006)
        push_to = contact + direction * dist_goal[:, None].clamp(max=0.03)
        z_push = torch.full_like(obj[:, 2], PUSH_Z) + ex.grasp_off[:, 2]
        z_high = torch.full_like(obj[:, 2], 0.10) + ex.approach_dz + ex.cruise_dz
        hover = standoff + ex.hover[:, :2]
        rel = tcp[:, :2] - obj[:, :2]
        along = (rel * direction).sum(-1)
        side = rel[:, 0] * direction[:, 1] - rel[:, 1] * direction[:, 0]
        down = tcp[:, 2] < z_push + LOW
        behind = (along < -half) & (along > -(half + STANDOFF + 0.01)) & (side.abs() < LINE)
        # Above the way down: within LINE of the segment from the hover to the stand-off.
        seg = standoff - hover
        s = ((tcp[:, :2] - hover) * seg).sum(-1) / (seg * seg).sum(-1).clamp_min(1e-12)
        nearest = hover + seg * s.clamp(0, 1)[:, None]
        above = (tcp[:, :2] - nearest).norm(dim=-1) < LINE
        holding = (ph == TRANSIT_PHASE) & (ex.timer < ex.pause)
        nxt = torch.where(
            dist_goal < DONE, 3,
            torch.where(down & behind, 2, torch.where(down, 4, torch.where(above & ~holding, 1, 0))),
        )  # fmt: skip
        up = torch.cat([tcp[:, :2], z_high[:, None]], 1)
        goal = torch.stack(
            [
                ex.transit_goal(torch.cat([hover, (z_high + ex.hover[:, 2])[:, None]], 1)),
                ex.line_up(torch.cat([standoff, z_push[:, None]], 1)),
                torch.cat([push_to, z_push[:, None]], 1),
                up,
                up,
            ],
            dim=1,
        )[torch.arange(env.nworld, device=env.device), nxt]
        # The timer counts the steps spent in one phase (a pause holds the transit's first ones).
        reached = nxt != ph
        # The jaw's wide face (along the finger slide axis) must face the push direction.
        yaw = wrap_quarter(torch.atan2(-direction[:, 0], direction[:, 1]))
        speed = torch.where(nxt == 2, PUSH_SPEED, SPEED)
        return Waypoint(goal, torch.ones_like(dist_goal), speed, yaw, reached, nxt)


def pushed(env) -> torch.Tensor:
    """(W,) bool: the object rests in the goal zone."""
    return env.rests_at_target


PUSH = TaskKind("push", TRANSIT_PHASE, PushPlanner, pushed)
