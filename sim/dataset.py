"""Demonstrations: the dataset type, its npz format, and batched collection with the expert.

On-disk format (`Demos.save`, numpy .npz, readable without this project):
    obs         (M, T, OBS_DIM) float32, zero after each episode's end
    actions     (M, T, 7) float32, zero after each episode's end
    lengths     (M,) int64       steps recorded per episode (to success, or the time-out)
    conditions  (M, d) float64   nominal condition p (m, rad)
    placed      (M, d) float64   where the object was really put (nominal plus reset jitter)
    success     (M,) bool
    attempts    (M,) int64       collections it took (failed demos are recollected)
    final       (M, 3) float64   the object's centre at the episode's end (m; absent in files
                                 written before it was recorded)
    meta        0-d str          JSON: task, backend, control_hz, embodiment, obs_layout, and
                                 with frames cameras and image_size
    images_00000, images_00001, ...
                (T_i, n_cam, S, S, 3) uint8, one member per episode i (5 digits), trimmed to
                its length: frames recorded with the observations (camera order as
                meta["cameras"], rgb, row 0 at the image top); absent without cameras. One
                episode reads alone: np.load(path)["images_00003"] inflates only that member.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from core.workspace import check_conditions, extent
from sim.difficulty import PRACTICE_RADIUS, RESET_YAW_PER_M
from sim.env import OBS_DIM, OBS_LAYOUT, ControlStep, TabletopEnv
from sim.expert import NOISE, PLAIN, ScriptedExpert, demonstrators


@dataclass(frozen=True)
class Demos:
    """M demonstrations, padded to a common length T (see the module docstring for shapes)."""

    obs: np.ndarray
    actions: np.ndarray
    lengths: np.ndarray
    conditions: np.ndarray
    placed: np.ndarray
    success: np.ndarray
    attempts: np.ndarray
    meta: dict = field(default_factory=dict)
    images: np.ndarray | None = None
    """(M, T, n_cam, S, S, 3) uint8 frames with the observations, zero after each episode's
    end; None when collected without cameras."""
    final: np.ndarray | None = None
    """(M, 3) the object's true centre (m) at each episode's end: how close to the target it came
    (the observed one may carry perception noise); None in files that predate it."""

    def __len__(self) -> int:
        return len(self.lengths)

    def episodes(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """[(obs (T_i, D), actions (T_i, 7))] trimmed to each episode's length."""
        return [(self.obs[i, :n], self.actions[i, :n]) for i, n in enumerate(self.lengths)]

    def subset(self, idx) -> Demos:
        idx = np.asarray(idx, dtype=np.int64)
        t = int(self.lengths[idx].max()) if len(idx) else 0
        images = None if self.images is None else self.images[idx, :t]
        final = None if self.final is None else self.final[idx]
        return Demos(
            self.obs[idx, :t], self.actions[idx, :t], self.lengths[idx], self.conditions[idx],
            self.placed[idx], self.success[idx], self.attempts[idx], dict(self.meta), images,
            final,
        )  # fmt: skip

    def save(self, path: str | Path) -> None:
        arrays = {k: getattr(self, k) for k in _ARRAYS}
        if self.images is not None:
            arrays |= {image_key(i): self.images[i, :n] for i, n in enumerate(self.lengths)}
        if self.final is not None:
            arrays["final"] = self.final
        np.savez_compressed(path, meta=np.array(json.dumps(self.meta)), **arrays)

    @classmethod
    def load(cls, path: str | Path) -> Demos:
        with np.load(path, allow_pickle=False) as f:
            meta = json.loads(str(f["meta"]))
            arrays = [f[k] for k in _ARRAYS]
            images = None
            if image_key(0) in f:
                obs, lengths = arrays[0], arrays[2]
                images = np.zeros(obs.shape[:2] + f[image_key(0)].shape[1:], np.uint8)
                for i, n in enumerate(lengths):
                    images[i, :n] = f[image_key(i)]
            final = f["final"] if "final" in f else None
            return cls(*arrays, meta=meta, images=images, final=final)


_ARRAYS = ("obs", "actions", "lengths", "conditions", "placed", "success", "attempts")
"""Demos' whole-dataset npz members, in field order."""


def image_key(episode: int) -> str:
    """The npz member holding one episode's frames (T_i, n_cam, S, S, 3)."""
    return f"images_{episode:05d}"


def _seed(*parts) -> int:
    """A 63-bit seed from any hashable parts, stable across processes (unlike hash())."""
    return int.from_bytes(hashlib.sha256(repr(parts).encode()).digest()[:8], "little") >> 1


def jitter(
    conditions: np.ndarray, sigma: np.ndarray, seeds: np.ndarray, std: np.ndarray | None = None
) -> np.ndarray:
    """Re-placement is never exact: nominal conditions (M, d) plus the reset jitter (seed per
    row), kept in P: the expert's own (NOISE.reset_xy sigma) where `std` (M,) is NaN or absent,
    else xy std `std` (m) and yaw RESET_YAW_PER_M times it (sim.difficulty)."""
    d = conditions.shape[1]
    sigma = np.asarray(sigma, dtype=np.float64)
    own = np.ones(len(conditions), bool) if std is None else np.isnan(std)
    scale = np.where(
        own[:, None],
        np.array([NOISE.reset_xy, NOISE.reset_xy, NOISE.reset_yaw][:d]),
        np.array([1.0, 1.0, RESET_YAW_PER_M][:d]),
    )
    factor = sigma if std is None else np.where(own, sigma, std)
    noise = np.stack([np.random.default_rng(int(s)).standard_normal(d) for s in seeds]).reshape(
        -1, d
    )
    lo, hi = extent(d)
    return np.clip(conditions + noise * scale * factor[:, None], lo, hi)


def practice_counts(nominal: np.ndarray, seeds: np.ndarray, operators: np.ndarray) -> np.ndarray:
    """(M,) r: how many earlier demonstrations (lower index) of the same seed, by the same
    operator, were at this nominal condition (within PRACTICE_RADIUS in xy, and its yaw
    counterpart for d = 3)."""
    d = nominal.shape[1]
    tol = np.array([PRACTICE_RADIUS, PRACTICE_RADIUS, RESET_YAW_PER_M * PRACTICE_RADIUS][:d])
    r = np.zeros(len(nominal), np.int64)
    for s in np.unique(seeds):
        rows = np.nonzero(seeds == s)[0]
        p, who = nominal[rows] / tol, operators[rows]
        near = (np.linalg.norm(p[:, None, :2] - p[None, :, :2], axis=-1) <= 1.0) & (
            np.abs(p[:, None, 2:] - p[None, :, 2:]) <= 1.0
        ).all(-1)
        same = near & (who[:, None] == who[None, :])
        r[rows] = np.tril(same, k=-1).sum(axis=1)
    return r


def rollout_expert(
    env: TabletopEnv,
    placed: np.ndarray,
    sigma: np.ndarray,
    seeds: np.ndarray,
    graph: bool | None = None,
    difficulty=PLAIN,
    obs_noise=0.0,
    obs_jitter=0.0,
    perceives: bool = False,
):
    """One batched expert episode per world; returns (obs (W,T,D), actions (W,T,7), lengths,
    success, images (W, T, n_cam, S, S, 3) uint8 recorded with obs, or None without cameras,
    final (W, 3) the object's centre after its episode's last recorded step).
    graph: capture the control step on CUDA (ControlStep; None: core.graphs.CONTROL_GRAPH);
    difficulty (one or (W,)) and the perception noise (one or (W,) each): see sim.expert and
    TabletopEnv.reset, every draw from the world's seed."""
    env.reset(placed, obs_noise=obs_noise, obs_jitter=obs_jitter, seeds=seeds)
    expert = ScriptedExpert(env, sigma, seeds, difficulty, perceives)
    w, steps, dev = env.nworld, env.max_steps, env.device
    # Recorded on the env's device and copied once at the end: a copy per step would make the
    # host wait for the GPU every control step.
    obs = torch.zeros(w, steps, OBS_DIM, device=dev)
    acts = torch.zeros(w, steps, 7, device=dev)
    lengths = torch.zeros(w, dtype=torch.long, device=dev)
    done = torch.zeros(w, dtype=torch.bool, device=dev)
    frames = (
        torch.zeros((w, steps, *env.images().shape[1:]), dtype=torch.uint8, device=dev)
        if env.cameras
        else None
    )
    o = env.observe()
    end = env.object_pos.clone()
    step = ControlStep(env, expert.act, graph)
    for t in range(steps):
        live = ~done
        # Recorded before the step: on CUDA the step overwrites o, the last step's observation.
        obs[:, t] = torch.where(live[:, None], o, 0.0)
        if frames is not None:
            frames[:, t] = env.images() * live[:, None, None, None, None]
        lengths += live.long()
        a, r = step()
        acts[:, t] = torch.where(live[:, None], a, 0.0)
        end = torch.where(live[:, None], env.object_pos, end)
        o, done = r.obs, done | r.done
        if env.finished(done, t):
            break
    env.check()
    t = int(lengths.max())
    return (
        obs[:, :t].cpu().numpy(), acts[:, :t].cpu().numpy(), lengths.cpu().numpy(),
        r.success.cpu().numpy(), None if frames is None else frames[:, :t].cpu().numpy(),
        end.cpu().numpy().astype(np.float64),
    )  # fmt: skip


def collect(
    task: str,
    conditions: np.ndarray,
    sigma,
    seed,
    device: str = "cpu",
    backend: str | None = None,
    max_attempts: int = 5,
    max_worlds: int | None = None,
    difficulty=PLAIN,
    obs_noise=0.0,
    obs_jitter=0.0,
    embodiment: dict | None = None,
    perceives: bool = False,
    cameras: tuple[str, ...] = (),
    image_size: int = 64,
    success_radius: float | None = None,
) -> Demos:
    """Runs all M expert episodes in one batched simulation (or batches of `max_worlds`).

    sigma, seed, difficulty (sim.expert.Difficulty), obs_noise and obs_jitter (m) are one value
    or one per episode (M,); episode j's noise, reset jitter, strategy, operator and perception
    noise depend on (seed[j], j-th occurrence of that seed) only. Failed demonstrations are
    recollected, each attempt with a fresh placement and expert noise, up to `max_attempts` in
    all. embodiment: TabletopEnv's tcp_offset, action_gain and calibration_yaw (default: the
    target robot); perceives: the expert reads the object position as observed (sim.expert). cameras,
    image_size: record these cameras' frames with the observations (Demos.images; TabletopEnv).
    success_radius: the tolerance (m) a demonstration is accepted at (None: the task's own).
    The difficulty's reset jitter sets the re-placement and its practice shrinks the noise of a
    demonstration by the earlier ones of its seed at its condition (sim.difficulty), counted
    with the operator of each episode's first attempt."""
    nominal = check_conditions(conditions)
    m = len(nominal)
    sigma = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (m,))
    if not (np.isfinite(sigma).all() and (sigma >= 0).all()):
        raise ValueError("sigma: every sigma must be a finite number >= 0")
    seed = np.broadcast_to(np.asarray(seed, dtype=np.int64), (m,))
    difficulty = list(difficulty) if isinstance(difficulty, list | tuple) else [difficulty] * m
    noise = np.stack(
        [np.broadcast_to(np.asarray(x, float), (m,)) for x in (obs_noise, obs_jitter)], 1
    )
    # Number each episode within its seed, so per-episode streams do not depend on the batch.
    index = np.zeros(m, dtype=np.int64)
    for s in np.unique(seed):
        index[seed == s] = np.arange(int((seed == s).sum()))
    size = min(m, max_worlds or m)
    env = TabletopEnv(
        task, size, device=device, backend=backend, cameras=cameras, image_size=image_size,
        success_radius=success_radius, **(embodiment or {}),
    )  # fmt: skip
    obs = np.zeros((m, env.max_steps, OBS_DIM), np.float32)
    images = (
        np.zeros((m, env.max_steps, *env.images().shape[1:]), np.uint8) if env.cameras else None
    )
    acts = np.zeros((m, env.max_steps, 7), np.float32)
    lengths, success = np.zeros(m, np.int64), np.zeros(m, bool)
    final = np.zeros((m, 3))
    placed, attempts = nominal.copy(), np.zeros(m, np.int64)
    todo, streams = np.arange(m), np.zeros(m, np.int64)
    reset_std = np.array([np.nan if d.reset_jitter is None else d.reset_jitter for d in difficulty])
    reset_sigma = sigma  # the re-placement is not the operator's: practice leaves it as it is
    for attempt in range(max_attempts):
        streams[todo] = [_seed(task, int(seed[j]), int(index[j]), attempt) for j in todo]
        placed[todo] = jitter(nominal[todo], reset_sigma[todo], streams[todo], reset_std[todo])
        if attempt == 0 and any(d.practice for d in difficulty):
            sigma, difficulty = _practised(nominal, seed, streams, sigma, difficulty)
        for start in range(0, len(todo), size):
            ids = todo[start : start + size]
            k = len(ids)
            # A short last batch repeats its last episode to fill the env's worlds.
            rows = np.concatenate([ids, np.repeat(ids[-1:], size - k)])
            o, a, n, ok, frames, end = rollout_expert(
                env, placed[rows], sigma[rows], streams[rows], difficulty=[difficulty[i] for i in rows],
                obs_noise=noise[rows, 0], obs_jitter=noise[rows, 1], perceives=perceives,
            )  # fmt: skip
            obs[ids, : o.shape[1]], acts[ids, : a.shape[1]] = o[:k], a[:k]
            lengths[ids], success[ids], final[ids] = n[:k], ok[:k], end[:k]
            if images is not None:
                # A recollected episode may be shorter than its failed attempt: clear the tail.
                images[ids] = 0
                images[ids, : frames.shape[1]] = frames[:k]
        attempts[todo] += 1
        todo = np.nonzero(~success)[0]
        if not len(todo):
            break
    t = int(lengths.max())
    meta = {"task": task, "backend": env.physics.name, "control_hz": env.control_hz,
            "embodiment": embodiment or {},
            "obs_layout": [list(x) for x in OBS_LAYOUT]}  # fmt: skip
    if images is not None:
        meta |= {"cameras": list(env.cameras), "image_size": env.image_size}
        images = images[:, :t]
    return Demos(
        obs[:, :t], acts[:, :t], lengths, nominal, placed, success, attempts, meta, images, final
    )


def _practised(nominal, seed, streams, sigma, difficulty):
    """Every episode's sigma (M,) and Difficulty list after its practice (sim.difficulty): the
    operator of its first attempt's stream has demonstrated its condition r times before."""
    who = demonstrators(difficulty, streams).operator
    r = practice_counts(nominal, seed, who)
    factor = (1.0 + r) ** -np.array([d.practice for d in difficulty])
    return sigma * factor, [d.practised(float(f)) for d, f in zip(difficulty, factor, strict=True)]
