"""The mechanisms that can make anchors pay (docs/mechanisms.md): the trial-spec fields that set
them, and what each stands for in a real collection, as the report's Mechanisms section says.

Anchors beat diverse sampling only when the per-demonstration error on what decides success is
comparable to the tolerance (C1), the learner averages repeats but not neighbouring conditions
(C2) and its error grows slowly away from the data (C3). Each field below moves one of these.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

MECHANISMS: dict[str, str] = {
    "task=stack_wall": (
        "an obstacle a team goes round either way: `stack_wall` puts a post across the transit "
        "that every demonstration passes on a side drawn for it, so a learner that averages an "
        "anchor's repeats takes the straight route between them into the post, density's cost "
        "under demonstrations of two strategies (C2 turned against anchors)"
    ),
    "policy.kind": (
        "the learner: `flow` pools every condition through one smooth fit; `knn` retrieves the "
        "demonstrations nearest in condition space (VINN-like), as small-data Diffusion Policy "
        "behaves like a lookup table (C2)"
    ),
    "policy.bandwidth": (
        "the retrieval's pooling radius b in unit condition coordinates: averages repeats when "
        "reset jitter < b < the diverse spacing, averages nothing at b = 0, everything at inf (C2)"
    ),
    "difficulty.grasp_offset": (
        "where the operator grips the object, a per-demonstration error nothing corrects: a "
        "teleoperator's grasp that is off-centre across the jaw (C1)"
    ),
    "difficulty.place_offset": (
        "where the operator lets go, uncorrected: the placement error of a teleoperated release "
        "(C1)"
    ),
    "difficulty.reset_jitter": (
        "how exactly a repeated condition is re-placed: a fixture or a careful reset keeps it "
        "below the learner's pooling radius (C2)"
    ),
    "difficulty.practice": (
        "operators getting more consistent as they repeat a condition (the power law of "
        "practice): anchor repeats are tighter than a diverse collection's first attempts (C1)"
    ),
    "difficulty.wrap_yaw": (
        "a behaviour that changes abruptly across the workspace (the grasp's quarter-turn jump, "
        "d = 3): a fit that averages neighbours across the jump is wrong on both sides (C3)"
    ),
    "difficulty.calibration_yaw": (
        "an arm whose position frame is off by a small yaw against the world the cameras see "
        "(a kinematic calibration error): the operator corrects it by sight, so the correction "
        "a demonstration carries depends on where the object is, and a learner that copies "
        "neighbouring conditions misses by the yaw times its distance to them (C3)"
    ),
    "eval.success_radius": (
        "the precision the task demands: a tolerance tighter than the demonstrations' own "
        "scatter makes their per-demonstration error decide success (C1)"
    ),
    "eval.accept_radius": (
        "the tolerance a demonstration is kept at: demonstrations accepted looser than they are "
        "scored carry errors the policy must average away (C1)"
    ),
    "train.stage1_steps": (
        "a fixed number of training steps whatever the data (the paper's 20k): a small "
        "distinct-condition set is fitted less in the same steps than repeats are (C3)"
    ),
}
"""Every mechanism and the one line the report gives it: a field that sets it away from its
default, or `field=value` where one value of a field with no neutral default sets it (the task:
a surrogate study is no mechanism)."""
MECHANISM_FIELDS = tuple(k for k in MECHANISMS if "=" not in k)
"""The mechanisms' fields that name a regime (analysis.regimes)."""


def mechanisms_in(records: Sequence[Mapping], defaults: Mapping[str, object]) -> list[str]:
    """The mechanisms some record sets, in MECHANISMS order."""

    def sets(key: str, r: Mapping) -> bool:
        field, _, value = key.partition("=")
        if value:
            return str(r.get(field)) == value
        return field in r and r[field] != defaults[field]

    return [key for key in MECHANISMS if any(sets(key, r) for r in records)]
