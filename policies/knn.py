"""Condition-local retrieval: a VINN-like nearest-neighbour action-chunk policy (kind `knn`).

Nothing is trained. The policy keeps its demonstrations and, for every observation:
1. reads the episode's condition u: the object's pose (x, y[, yaw]) in unit coordinates while
   it rests where it was placed, latched once it is lifted (a rollout refreshes it every time
   the object is back at rest, so each new episode reads its own);
2. weighs every demonstration by a Gaussian kernel of its distance in condition space,
   w_i ~ exp(-|u - u_i|^2 / (2 b^2)), b the bandwidth (0: only the nearest demonstration;
   inf: all alike), the pooling radius of docs/mechanisms.md;
3. retrieves, in each demonstration, the frame nearest the current state in object- and
   target-relative features (TCP minus object, TCP minus target, jaw opening, gripper command,
   object height), as VINN retrieves by an embedding of the observation;
4. re-anchors each retrieved chunk: its commanded TCP positions relative to the object while
   the demonstration's object still rested, relative to the target once it was lifted, are
   placed on the current object or target; the weighted mean of these paths, differenced from
   the current command, is the chunk's position deltas; the gripper command is the weighted
   mean of the demonstrations' (the env closes above 0.5), and so are the rotation deltas (the
   flow policy's held dims are not held here: averaging them is what retrieval does anyway).

So an anchor's repeats are averaged (where the hand grips and lets go, the success-critical
offsets, averaged over r repeats), while a condition far from every demonstration borrows the
nearest ones' relative paths: the estimator the bound of docs/architecture.md speaks of, with an
explicit pooling radius. `fit_bandwidth` picks b by leave-one-out on the demonstrations alone.

Shapes: a member's memory holds n demonstrations padded to T frames; queries are (B, D) rows
of the state observation (sim.env's layout, columns named by a RetrievalLayout).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields, replace

import torch
from torch import Tensor

from policies.config import PolicyConfig
from policies.data import chunk_windows
from policies.model import check_tensor

POS_SCALE = 0.01
"""Feature length scale (m): frames 1 cm apart in relative position are 1 apart."""
GRIP_WEIGHT = 3.0
"""Feature weight of the gripper command: a frame with the other command is 3 cm away."""
LIFTED = 0.005
"""The object counts as lifted this far (m) above its resting height."""
BANDWIDTHS = (0.0, 0.01, 0.02, 0.03, 0.05, 0.08, 0.12, 0.2, 0.35, 0.6, math.inf)
"""Candidates of the leave-one-out bandwidth choice (unit condition coordinates)."""
LOO_STRIDE = 8
"""Leave-one-out queries every this many frames of a held-out demonstration (a rollout
replans every Ta = 8 steps)."""
QUERY_BLOCK = 256
"""Query rows matched against a memory per call (bounds the (B, n, T) distance array)."""


@dataclass(frozen=True)
class RetrievalLayout:
    """Columns of a state row that retrieval reads, and the condition space it weighs in."""

    object_pos: tuple[int, int, int]
    object_rot6d: tuple[int, ...]
    """The object's rotation matrix' first two columns (yaw = atan2(r10, r00))."""
    target_pos: tuple[int, int, int]
    tcp_pos: tuple[int, int, int]
    tcp_cmd: tuple[int, int, int]
    finger: int
    gripper: int
    rest_z: float
    """The object centre's height (m) resting on the table."""
    low: tuple[float, ...]
    """(d,) the condition space's lower corner (m, rad): unit coordinates are (p - low) / span."""
    high: tuple[float, ...]

    @property
    def d(self) -> int:
        return len(self.low)

    def condition(self, obs: Tensor) -> Tensor:
        """(B, D) -> (B, d) the object's pose in unit coordinates."""
        pos = obs[:, list(self.object_pos[:2])]
        if self.d == 3:
            r = obs[:, list(self.object_rot6d)]
            pos = torch.cat([pos, torch.atan2(r[:, 1], r[:, 0])[:, None]], dim=1)
        low = torch.tensor(self.low, dtype=obs.dtype, device=obs.device)
        high = torch.tensor(self.high, dtype=obs.dtype, device=obs.device)
        return (pos - low) / (high - low)

    def lifted(self, obs: Tensor) -> Tensor:
        """(B, D) -> (B,) bool: the object is off the spot it rested on."""
        return obs[:, self.object_pos[2]] > self.rest_z + LIFTED

    def features(self, obs: Tensor) -> Tensor:
        """(B, D) -> (B, 9) the frame-matching features."""
        obj, tcp = obs[:, list(self.object_pos)], obs[:, list(self.tcp_pos)]
        target = obs[:, list(self.target_pos)]
        return torch.cat(
            [
                (tcp - obj) / POS_SCALE,
                (tcp - target) / POS_SCALE,
                obs[:, [self.finger]] / POS_SCALE,
                obs[:, [self.gripper]] * GRIP_WEIGHT,
                (obs[:, [self.object_pos[2]]] - self.rest_z) / POS_SCALE,
            ],
            dim=1,
        )

    def anchors(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """(B, D) -> the object's and the target's positions, (B, 3) each."""
        return obs[:, list(self.object_pos)], obs[:, list(self.target_pos)]


@dataclass(frozen=True)
class Memory:
    """One member's demonstrations, precomputed for retrieval (n demos padded to T frames)."""

    conditions: Tensor
    """(n, d) each demonstration's condition, unit coordinates."""
    features: Tensor
    """(n, T, F) frame features; padded frames are never retrieved (`valid`)."""
    valid: Tensor
    """(n, T) bool."""
    on_target: Tensor
    """(n, T) bool: the frame's chunk is anchored on the target (the object was lifted)."""
    path: Tensor
    """(n, T, H, 3) the chunk's commanded TCP positions relative to the frame's anchor (m)."""
    grip: Tensor
    """(n, T, H) the chunk's gripper commands."""
    rotation: Tensor
    """(n, T, H, 3) the chunk's rotation deltas."""

    @property
    def size(self) -> int:
        return len(self.conditions)

    @property
    def device(self) -> torch.device:
        return self.conditions.device

    def to(self, device: torch.device | str) -> Memory:
        """The memory on `device`: retrieval is a handful of batched matrix ops per query
        block, so on a GPU the rollout's decoding stays there (no host round trip per chunk)."""
        return replace(self, **{f.name: getattr(self, f.name).to(device) for f in fields(self)})


def build_memory(
    episodes: Sequence[tuple[Tensor, Tensor]], layout: RetrievalLayout, horizon: int
) -> Memory:
    """A member's memory from its demonstrations [(obs (T_i, D), actions (T_i, A))]."""
    if not episodes:
        raise ValueError("episodes: a retrieval policy needs at least one demonstration")
    n, t_max = len(episodes), max(len(o) for o, _ in episodes)
    a_dim = episodes[0][1].shape[1]
    f_dim = layout.features(episodes[0][0][:1].float()).shape[1]
    conds = torch.zeros(n, layout.d)
    feats = torch.zeros(n, t_max, f_dim)
    valid = torch.zeros(n, t_max, dtype=torch.bool)
    on_target = torch.zeros(n, t_max, dtype=torch.bool)
    path = torch.zeros(n, t_max, horizon, 3)
    grip = torch.zeros(n, t_max, horizon)
    rotation = torch.zeros(n, t_max, horizon, 3)
    for i, (o, a) in enumerate(episodes):
        o, a = torch.as_tensor(o).float(), torch.as_tensor(a).float()
        if len(o) == 0:
            raise ValueError(f"episodes[{i}]: a demonstration needs at least one step")
        t = len(o)
        conds[i] = layout.condition(o[:1])[0]
        feats[i, :t], valid[i, :t] = layout.features(o), True
        lifted = torch.cummax(layout.lifted(o).int(), dim=0).values.bool()
        on_target[i, :t] = lifted
        obj, target = layout.anchors(o)
        anchor = torch.where(lifted[:, None], target, obj)
        # The chunk from frame s is actions s .. s + H - 1, nothing past the episode's end.
        padded = torch.cat([a, torch.zeros(horizon, a_dim)])
        windows = padded.unfold(0, horizon, 1)[:t].transpose(1, 2)  # (t, H, A)
        cmd = o[:, list(layout.tcp_cmd)]
        path[i, :t] = cmd[:, None] + torch.cumsum(windows[..., :3], dim=1) - anchor[:, None]
        last_grip = torch.cat([a[:, 6], a[-1:, 6].expand(horizon)])
        grip[i, :t] = last_grip.unfold(0, horizon, 1)[:t]
        rotation[i, :t] = windows[..., 3:6]
    return Memory(conds, feats, valid, on_target, path, grip, rotation)


def kernel_weights(dist: Tensor, bandwidth: float) -> Tensor:
    """(B, n) condition distances -> (B, n) weights summing to 1 per row; inf distances (left
    out) get none. Bandwidth 0: the nearest demonstration alone (the first of ties)."""
    if bandwidth == 0:
        return torch.nn.functional.one_hot(dist.argmin(dim=1), dist.shape[1]).to(dist.dtype)
    if math.isinf(bandwidth):
        w = torch.isfinite(dist).to(dist.dtype)
        return w / w.sum(dim=1, keepdim=True)
    return torch.softmax(-(dist**2) / (2 * bandwidth**2), dim=1)


def _retrieve(mem: Memory, feats: Tensor) -> Tensor:
    """(B, F) features -> (B, n) each demonstration's frame nearest to each query."""
    f = mem.features.reshape(-1, feats.shape[1])  # (n T, F)
    d2 = (feats**2).sum(1, keepdim=True) - 2 * feats @ f.T + (f**2).sum(1)[None]
    d2 = d2.reshape(len(feats), mem.size, -1).masked_fill(~mem.valid[None], math.inf)
    return d2.argmin(dim=2)


def _paths(
    mem: Memory, frames: Tensor, obj: Tensor, target: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """Every demonstration's retrieved chunk re-anchored on the current object or target:
    frames (B, n) -> positions (B, n, H, 3), gripper (B, n, H), rotations (B, n, H, 3)."""
    i = torch.arange(mem.size, device=frames.device)[None].expand_as(frames)
    on_target = mem.on_target[i, frames]  # (B, n)
    anchor = torch.where(on_target[..., None], target[:, None], obj[:, None])  # (B, n, 3)
    return anchor[:, :, None] + mem.path[i, frames], mem.grip[i, frames], mem.rotation[i, frames]


class RetrievalPolicy:
    """M retrieval members, each its own memory and bandwidth, with the part of `Ensemble`'s
    interface that evaluation uses (cfg, size, lora, device, chunk_sampler, member, stack)."""

    lora = None

    def __init__(
        self,
        cfg: PolicyConfig,
        layout: RetrievalLayout,
        memories: Sequence[Memory],
        bandwidths: Sequence[float],
    ) -> None:
        if len(memories) != len(bandwidths) or not memories:
            raise ValueError(
                f"memories/bandwidths: {len(memories)} and {len(bandwidths)}; give one of each "
                "per member, at least one"
            )
        for b in bandwidths:
            if not (b >= 0):
                raise ValueError(f"bandwidths: {b} must be >= 0 (inf pools every demo)")
        self.cfg, self.layout = cfg, layout
        self.memories, self.bandwidths = list(memories), [float(b) for b in bandwidths]

    @property
    def size(self) -> int:
        return len(self.memories)

    @property
    def device(self) -> torch.device:
        """Where the memories are, and so where decoding runs."""
        return self.memories[0].device

    def member(self, m: int) -> RetrievalPolicy:
        if not 0 <= m < self.size:
            raise ValueError(f"m: member {m} is out of range 0..{self.size - 1}")
        return RetrievalPolicy(self.cfg, self.layout, [self.memories[m]], [self.bandwidths[m]])

    @staticmethod
    def stack(policies: Sequence[RetrievalPolicy]) -> RetrievalPolicy:
        if not policies:
            raise ValueError("policies: nothing to stack")
        first = policies[0]
        for i, p in enumerate(policies):
            if p.cfg != first.cfg or p.layout != first.layout:
                raise ValueError(f"policies[{i}]: config or layout differs from policies[0]")
        return RetrievalPolicy(
            first.cfg, first.layout, [m for p in policies for m in p.memories],
            [b for p in policies for b in p.bandwidths],
        )  # fmt: skip

    @torch.no_grad()
    def decode(self, obs: Tensor, conditions: Tensor) -> Tensor:
        """obs (M, B, D) and the episodes' conditions (M, B, d) -> chunks (M, B, H, A)."""
        check_tensor(obs, "obs", (self.size, None, self.cfg.input_dim))
        obs, conditions = obs.float().to(self.device), conditions.to(self.device)
        return torch.stack([self._decode_rows(m, obs[m], conditions[m]) for m in range(self.size)])

    def _decode_rows(self, m: int, obs: Tensor, cond: Tensor) -> Tensor:
        """Member m's chunks (B, H, A) for obs (B, D) and conditions (B, d), QUERY_BLOCK rows
        at a time."""
        return torch.cat(
            [
                self._decode_block(m, obs[s : s + QUERY_BLOCK], cond[s : s + QUERY_BLOCK])
                for s in range(0, len(obs), QUERY_BLOCK)
            ]
        )

    def _decode_block(self, m: int, obs: Tensor, cond: Tensor) -> Tensor:
        mem, lay = self.memories[m], self.layout
        frames = _retrieve(mem, lay.features(obs))
        w = kernel_weights(torch.cdist(cond.float(), mem.conditions), self.bandwidths[m])
        obj, target = lay.anchors(obs)
        pos, grip, rot = _paths(mem, frames, obj, target)
        path = torch.einsum("bn,bnhk->bhk", w, pos)
        start = obs[:, list(lay.tcp_cmd)][:, None]
        dpos = torch.diff(torch.cat([start, path], dim=1), dim=1)
        rot = torch.einsum("bn,bnhk->bhk", w, rot)
        grip = torch.einsum("bn,bnh->bh", w, grip)
        return torch.cat([dpos, rot, grip[..., None]], dim=2)

    def latched(self, obs: Tensor) -> Tensor:
        """(T, D) one episode's rows in order -> (T, d) its condition at each step as a rollout
        reads it: the object's pose at the last step it rested."""
        steps = torch.arange(len(obs), device=obs.device)
        resting = torch.where(~self.layout.lifted(obs), steps, 0)
        return self.layout.condition(obs)[torch.cummax(resting, dim=0).values]

    @torch.no_grad()
    def deviation(self, probe_episodes: Sequence[Sequence[tuple[Tensor, Tensor]]]) -> list[Tensor]:
        """Teacher-forced e(p) of every probe demonstration of every member, as
        policies.scoring.deviation defines it for the flow policy: at every step of the demo,
        the chunk decoded from its own observation against the demonstrated one (the last
        action repeated past the end), the mean absolute difference over the chunk and the
        action dims, averaged over the steps. Returns one (n_m,) tensor per member."""
        if len(probe_episodes) != self.size:
            raise ValueError(f"probe_episodes: {len(probe_episodes)} lists for {self.size} members")
        out = []
        for m, demos in enumerate(probe_episodes):
            e = []
            for o, a in demos:
                o = torch.as_tensor(o).float().to(self.device)
                a = torch.as_tensor(a).float().to(self.device)
                chunks = self._decode_rows(m, o, self.latched(o))
                e.append((chunks - chunk_windows(a, self.cfg.horizon)).abs().mean())
            out.append(torch.stack(e) if e else torch.zeros(0))
        return out

    def chunk_sampler(self, graph: bool | None = None) -> Callable[..., Tensor]:
        """decode(obs (M, B, D), generator=None) -> chunks (M, B, H, A) for a rollout: the
        episode's condition is read from the observation while the object rests and latched
        once it is lifted (module docstring). Deterministic: the generator is not used."""
        latched: list[Tensor] = []

        def decode(obs: Tensor, generator: torch.Generator | None = None) -> Tensor:
            flat = obs.float().to(self.device).reshape(-1, obs.shape[-1])
            now = self.layout.condition(flat)
            resting = ~self.layout.lifted(flat)
            if not latched or latched[0].shape != now.shape:
                latched[:] = [now]
            latched[0] = torch.where(resting[:, None], now, latched[0])
            cond = latched[0].reshape(*obs.shape[:2], -1)
            return self.decode(obs, cond).to(obs.device)

        return decode


def loo_errors(
    mem: Memory, layout: RetrievalLayout, episodes: Sequence[tuple[Tensor, Tensor]],
    bandwidths: Sequence[float] = BANDWIDTHS,
) -> Tensor:  # fmt: skip
    """(len(bandwidths),) the leave-one-out error of each bandwidth: every LOO_STRIDE-th frame
    of every demonstration is a query answered by the others, its error the mean distance (m)
    between the re-anchored chunk path and the demonstration's own."""
    total = torch.zeros(len(bandwidths), device=mem.device)
    count = 0
    for j, (o, _) in enumerate(episodes):
        o = torch.as_tensor(o).float().to(mem.device)
        rows = torch.arange(0, len(o), LOO_STRIDE)
        q = o[rows]
        frames = _retrieve(mem, layout.features(q))
        obj, target = layout.anchors(q)
        pos, _, _ = _paths(mem, frames, obj, target)
        own = pos[:, j]  # the demonstration's own chunk, re-anchored where it was
        dist = torch.cdist(layout.condition(o[:1]).expand(len(q), -1), mem.conditions)
        dist[:, j] = math.inf
        for k, b in enumerate(bandwidths):
            path = torch.einsum("bn,bnhk->bhk", kernel_weights(dist, b), pos)
            total[k] += (path - own).norm(dim=-1).mean(dim=1).sum()
        count += len(rows)
    return (total / max(count, 1)).cpu()


def fit_bandwidth(
    mem: Memory, layout: RetrievalLayout, episodes: Sequence[tuple[Tensor, Tensor]],
    bandwidths: Sequence[float] = BANDWIDTHS,
) -> float:  # fmt: skip
    """The bandwidth of least leave-one-out error (the first of ties); with one demonstration,
    nothing to leave out: inf (it is every demonstration there is)."""
    if mem.size < 2:
        return math.inf
    return float(bandwidths[int(loo_errors(mem, layout, episodes, bandwidths).argmin())])
