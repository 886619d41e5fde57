"""The record of a demonstration's sources of difficulty beyond the expert's sigma.

Torch-free, so trial specs read it without loading the simulator: each field is declared once,
here, with its default, its bounds and its description (`knob`), which the record checks and
from which workers.settings generates the spec's DifficultySettings. The expert (sim.expert)
takes the strategy, operator, pause and offset fields; the collection (sim.dataset.collect)
takes the reset jitter and the practice.

- strategies: one of `modes` transit routes, bowing sideways by up to `mode_separation`, the
  first with probability 1 - mode_prob;
- operator noise: heavy-tailed offsets of scale `operator_noise` on the free-space waypoints,
  which the contact waypoints then correct; `operators` styles, one drawn per demonstration;
- pauses: with probability `pause_prob` the demonstration holds still mid-transport;
- success-critical offsets: a per-demonstration xy offset of the grasp point (std
  `grasp_offset`, m per axis) and of the place point (std `place_offset`), which nothing
  corrects: where the hand grips the object and where it lets go is where the object ends up;
- reset jitter: a repeated nominal condition is re-placed with xy ~ N(0, reset_jitter^2) (m) and,
  for d = 3, yaw ~ N(0, (RESET_YAW_PER_M reset_jitter)^2); None: the expert's own 5 mm sigma;
- practice: an operator who has demonstrated a condition r times before (in collection order,
  within PRACTICE_RADIUS of it) is more consistent: the demonstration's noise (sigma, the
  operator noise and the offsets above, not the reset jitter) scales by (1 + r)^(-practice);
- the grasp wrap: the box and the jaw repeat every quarter turn, so the expert grasps at the
  object yaw's equivalent in a window a quarter turn wide, [wrap_yaw - pi/2, wrap_yaw); where
  the yaw crosses wrap_yaw its grasp jumps by a quarter turn. None: [-pi/4, pi/4), whose edges
  are the yaw range's (core.workspace), so no condition sees the jump; wrap_yaw = 0 puts it in
  the middle of the range (d = 3), a discontinuity an averaging learner cannot fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

RESET_YAW_PER_M = 10.0
"""Yaw jitter (rad) per metre of xy reset jitter: the expert's own ratio (0.05 rad to 5 mm)."""
PRACTICE_RADIUS = 0.005
"""Two nominal conditions this close (m, in xy; yaw within RESET_YAW_PER_M times it) count as
the same condition for practice: inside the reset jitter of the default expert, far below the
spacing of any design the sweeps run."""

MAX_CALIBRATION_YAW = 0.2
"""The largest yaw (rad, about 11 degrees) an arm's position frame may be off by against the
world (sim.env's calibration_yaw: a property of the robot, so not a field of the record below)."""


def knob(default: float | None, low: float, high: float, description: str):
    """A field of Difficulty: its default (None: the field's own rule, see its description), the
    closed range [low, high] a set value must lie in, and what it means."""
    return field(default=default, metadata={"ge": low, "le": high, "description": description})


@dataclass(frozen=True)
class Difficulty:
    """A demonstration's sources of difficulty beyond sigma (see the module docstring); every
    default leaves the demonstrations as the plain expert makes them."""

    modes: int = knob(1, 1, 4, "strategies the expert picks among, once per demonstration")
    mode_prob: float = knob(0.5, 0, 1, "probability of a strategy other than the first")
    mode_separation: float = knob(
        0.06, 0, 0.15, "lateral spread (m) of the strategies' transport routes"
    )
    operator_noise: float = knob(
        0.0, 0, 0.05, "scale (m) of heavy-tailed per-demo free-space offsets"
    )
    operators: int = knob(1, 1, 16, "operators, each with a style, one drawn per demonstration")
    pause_prob: float = knob(
        0.0, 0, 1, "probability that a demonstration holds still mid-transport"
    )
    grasp_offset: float = knob(
        0.0, 0, 0.03, "std (m per axis) of the per-demo grasp point offset, never corrected"
    )
    place_offset: float = knob(
        0.0, 0, 0.03, "std (m per axis) of the per-demo place point offset, never corrected"
    )
    reset_jitter: float | None = knob(
        None, 0, 0.03, "std (m) of a repeated condition's re-placement (None: 5 mm times sigma)"
    )
    practice: float = knob(
        0.0, 0, 4, "alpha: a demo's noise times (1 + earlier demos at its condition)^-alpha"
    )
    wrap_yaw: float | None = knob(
        None, -math.pi / 4, math.pi / 4,
        "object yaw (rad) where the grasp turns a quarter (None: the range's edges)",
    )  # fmt: skip

    def __post_init__(self) -> None:
        for f in fields(self):
            value, low, high = getattr(self, f.name), f.metadata["ge"], f.metadata["le"]
            if value is not None and not low <= value <= high:  # NaN fails too
                raise ValueError(f"{f.name}: {value} must be in [{low:g}, {high:g}]")

    def route_offsets(self) -> np.ndarray:
        """(modes,) the strategies' sideways bows (m): symmetric about the straight route."""
        if self.modes == 1:
            return np.zeros(1)
        return self.mode_separation * np.linspace(-1.0, 1.0, self.modes)

    def mode_probs(self) -> np.ndarray:
        """(modes,) the first strategy keeps 1 - mode_prob, the others share mode_prob."""
        if self.modes == 1:
            return np.ones(1)
        rest = np.full(self.modes - 1, self.mode_prob / (self.modes - 1))
        return np.concatenate([[1.0 - self.mode_prob], rest])

    def practised(self, factor: float) -> Difficulty:
        """This difficulty with its operator's noise (operator noise and offsets) times factor."""
        if factor == 1.0:
            return self
        return Difficulty(
            **{
                **self.__dict__,
                "operator_noise": self.operator_noise * factor,
                "grasp_offset": self.grasp_offset * factor,
                "place_offset": self.place_offset * factor,
            }
        )


PLAIN = Difficulty()
