"""The task registry: each task's fixtures, object, target, tolerances and kind (sim.kinds: how
the expert moves and the physical success test).

Kept free of Warp and torch imports at module level so that specs can validate task names cheaply.
Positions in metres; the table top is z = 0.
"""

from __future__ import annotations

from dataclasses import dataclass, replace


@dataclass(frozen=True)
class Task:
    """One tabletop task. The object starts at the condition p = (x, y[, yaw]) on the table."""

    name: str
    kind: str
    """Its task kind (sim.kinds): how the expert moves and what counts as success."""
    object_half: tuple[float, float, float]
    """Half-sizes (m) of the box object."""
    target: tuple[float, float]
    """(x, y) of the target block, pad or goal zone centre."""
    place_z: float
    """Object centre height (m) when the task is done."""
    success_radius: float
    """Largest xy distance (m) of the object centre from the target that counts as success."""
    episode_s: float
    """Episode length (s) before time-out: about 1.3x the expert's slowest successful
    demonstration at the default noise, so a policy as slow as the slowest demo still fits
    (`python -m bench.episode_s TASK` measures it)."""
    fixtures: str
    """MJCF of the static fixtures (world-attached geoms)."""
    hold_s: float = 0.5
    """The success condition must hold this long (s) with the object released."""
    detour: float = 0.0
    """A fixture blocks the straight transit: the expert bows this far (m) sideways around it,
    to a side drawn per demonstration (sim.expert), so two demonstrations of one condition may
    take opposite routes and their average runs into the fixture."""

    @property
    def object_xml(self) -> str:
        hx, hy, hz = self.object_half
        return (
            f'<body name="object" pos="0.5 0 {hz}"><freejoint name="object_free"/>'
            f'<geom name="object_geom" class="object" type="box" size="{hx} {hy} {hz}" '
            f'rgba="0.8 0.2 0.2 1" density="600"/></body>'
        )

    @property
    def object_qpos(self) -> tuple[float, ...]:
        return (0.5, 0.0, self.object_half[2], 1.0, 0.0, 0.0, 0.0)


TASKS: dict[str, Task] = {}
"""Every task by name. Sites read it when they check a name, never a copy made at import, so a
task registered from anywhere before a spec is validated is accepted everywhere."""


def register(task: Task) -> Task:
    if task.name in TASKS:
        raise ValueError(f"task: {task.name!r} is registered twice")
    TASKS[task.name] = task
    return task


def block(x: float, y: float) -> str:
    """The MJCF of `stack`'s target block, a 5 cm box 4 cm tall, centred at (x, y): the fixtures
    of a task made from STACK with its target moved (`replace(STACK, target=(x, y), ...)`)."""
    return (
        '<geom name="target" class="fixture" type="box" size="0.025 0.025 0.02" '
        f'pos="{x} {y} 0.02" rgba="0.2 0.5 0.8 1"/>'
    )


STACK = register(
    Task(
        name="stack",
        kind="pick_place",
        object_half=(0.02, 0.02, 0.02),
        target=(0.52, 0.27),
        place_z=0.04 + 0.02,
        success_radius=0.02,
        episode_s=10.0,
        fixtures=block(0.52, 0.27),
    )
)
register(
    Task(
        name="place",
        kind="pick_place",
        object_half=(0.018, 0.018, 0.03),
        target=(0.52, -0.27),
        place_z=0.006 + 0.03,
        success_radius=0.04,
        episode_s=10.0,
        fixtures=(
            '<geom name="target" class="fixture" type="box" size="0.06 0.06 0.003" '
            'pos="0.52 -0.27 0.003" rgba="0.2 0.7 0.3 1"/>'
        ),
    )
)
register(
    Task(
        name="push",
        kind="push",
        object_half=(0.025, 0.025, 0.02),
        target=(0.55, 0.26),
        place_z=0.02,
        success_radius=0.05,
        episode_s=12.0,
        hold_s=0.25,
        fixtures=(
            '<geom name="target" class="marker" type="cylinder" size="0.05 0.0005" '
            'pos="0.55 0.26 0.0005" rgba="0.9 0.8 0.1 0.6"/>'
        ),
    )
)

# `stack` with its target moved back and a post 3 cm wide and 30 cm tall 12 cm before it:
# every straight route from the workspace runs into the post (tested), and either bow of
# `detour` clears it.
register(
    replace(
        STACK,
        name="stack_wall",
        target=(0.52, 0.36),
        episode_s=13.0,
        fixtures=block(0.52, 0.36)
        + '<geom name="wall" class="fixture" type="box" size="0.015 0.01 0.15" '
        'pos="0.52 0.24 0.15" rgba="0.5 0.5 0.5 1"/>',
        detour=0.25,
    )
)


def get_task(name: str) -> Task:
    if name not in TASKS:
        raise ValueError(f"task: unknown task {name!r}; use one of {', '.join(TASKS)}")
    return TASKS[name]
