"""The observation modes a trial's policy may see the world in, each a record of what it keeps
of the env's state and whether it renders camera frames; workers.settings validates against them
and workers.observation builds the policy's inputs by them.

Torch-free, like policies.kinds, so the driver validates specs without loading torch.
"""

from __future__ import annotations

from dataclasses import dataclass

PROPRIOCEPTION = (
    "joint_pos",
    "finger_opening",
    "tcp_pos",
    "tcp_rot6d",
    "tcp_pos_cmd",
    "gripper_cmd",
)
"""The state fields (sim.env.OBS_LAYOUT) the robot knows of itself without a pose estimator:
no object or target pose."""


@dataclass(frozen=True)
class ObservationMode:
    name: str
    keeps: tuple[str, ...] | None
    """The fields of the env's state (sim.env.OBS_LAYOUT) the policy takes, in the layout's
    order whatever the order here; None: every field."""
    renders: bool
    """The policy also sees camera frames (observation.cameras at observation.image_size)."""

    def sees(self, field: str) -> bool:
        """Whether the policy's state input holds state field `field`."""
        return self.keeps is None or field in self.keeps


OBSERVATION_MODES: dict[str, ObservationMode] = {
    "state": ObservationMode("state", keeps=None, renders=False),
    "rgb": ObservationMode("rgb", keeps=PROPRIOCEPTION, renders=True),
    "rgb+state": ObservationMode("rgb+state", keeps=None, renders=True),
}


def observation_mode(name: str) -> ObservationMode:
    """The record of observation mode `name`."""
    if name not in OBSERVATION_MODES:
        raise ValueError(
            f"observation.mode: unknown mode {name!r}; use one of {', '.join(OBSERVATION_MODES)}"
        )
    return OBSERVATION_MODES[name]
