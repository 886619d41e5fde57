"""Demonstrations: the dataset type, its npz format, and batched collection with the expert.

On-disk format (`Demos.save`, numpy .npz, readable without this project):
    obs         (M, T, OBS_DIM) float32, zero after each episode's end
    actions     (M, T, 7) float32, zero after each episode's end
    lengths     (M,) int64       steps recorded per episode (to success, or the time-out)
    conditions  (M, d) float64   nominal condition p (m, rad)
    placed      (M, d) float64   where the object was really put (nominal plus reset jitter)
    success     (M,) bool
    attempts    (M,) int64       collections it took (failed demos are recollected)
    meta        0-d str          JSON: task, sigma, seed, backend, control_hz, obs_layout
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from sim.env import OBS_DIM, OBS_LAYOUT, TabletopEnv
from sim.expert import NOISE, ScriptedExpert
from sim.workspace import check_conditions, extent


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

    def __len__(self) -> int:
        return len(self.lengths)

    def episodes(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """[(obs (T_i, D), actions (T_i, 7))] trimmed to each episode's length."""
        return [(self.obs[i, :n], self.actions[i, :n]) for i, n in enumerate(self.lengths)]

    def subset(self, idx) -> Demos:
        idx = np.asarray(idx, dtype=np.int64)
        t = int(self.lengths[idx].max()) if len(idx) else 0
        return Demos(
            self.obs[idx, :t], self.actions[idx, :t], self.lengths[idx], self.conditions[idx],
            self.placed[idx], self.success[idx], self.attempts[idx], dict(self.meta),
        )  # fmt: skip

    def save(self, path: str | Path) -> None:
        arrays = {
            k: getattr(self, k)
            for k in ("obs", "actions", "lengths", "conditions", "placed", "success", "attempts")
        }
        np.savez_compressed(path, meta=np.array(json.dumps(self.meta)), **arrays)

    @classmethod
    def load(cls, path: str | Path) -> Demos:
        with np.load(path, allow_pickle=False) as f:
            meta = json.loads(str(f["meta"]))
            return cls(
                *(
                    f[k]
                    for k in (
                        "obs",
                        "actions",
                        "lengths",
                        "conditions",
                        "placed",
                        "success",
                        "attempts",
                    )
                ),
                meta=meta,
            )

    @staticmethod
    def concat(parts: list[Demos]) -> Demos:
        t = max(p.obs.shape[1] for p in parts)

        def pad(a):
            return np.pad(a, ((0, 0), (0, t - a.shape[1]), (0, 0)))

        return Demos(
            np.concatenate([pad(p.obs) for p in parts]), np.concatenate([pad(p.actions) for p in parts]),
            *(np.concatenate([getattr(p, k) for p in parts]) for k in ("lengths", "conditions", "placed", "success", "attempts")),
            meta=dict(parts[0].meta),
        )  # fmt: skip


def _seed(*parts) -> int:
    """A 63-bit seed from any hashable parts, stable across processes (unlike hash())."""
    return int.from_bytes(hashlib.sha256(repr(parts).encode()).digest()[:8], "little") >> 1


def jitter(conditions: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Re-placement is never exact: nominal conditions plus the expert's reset jitter, kept in P."""
    d = conditions.shape[1]
    scale = np.array([NOISE.reset_xy, NOISE.reset_xy, NOISE.reset_yaw][:d]) * sigma
    lo, hi = extent(d)
    return np.clip(conditions + rng.normal(size=conditions.shape) * scale, lo, hi)


def rollout_expert(env: TabletopEnv, placed: np.ndarray, sigma: float, seed: int):
    """One batched expert episode per world; returns (obs (W,T,D), actions (W,T,7), lengths, success)."""
    env.reset(placed, seed=seed)
    expert = ScriptedExpert(env, sigma, seed)
    w, steps = env.nworld, env.max_steps
    obs = torch.zeros(w, steps, OBS_DIM)
    acts = torch.zeros(w, steps, 7)
    lengths = torch.zeros(w, dtype=torch.long)
    done = torch.zeros(w, dtype=torch.bool, device=env.device)
    o = env.observe()
    for t in range(steps):
        a = expert.act()
        live = (~done).cpu()
        obs[live, t], acts[live, t] = o[~done].cpu(), a[~done].cpu()
        lengths += live.long()
        r = env.step(a)
        o, done = r.obs, done | r.done
        if bool(done.all()):
            break
    env.check_overflow()
    return obs.numpy(), acts.numpy(), lengths.numpy(), r.success.cpu().numpy()


def collect(
    task: str,
    conditions: np.ndarray,
    sigma: float,
    seed: int,
    device: str = "cpu",
    backend: str | None = None,
    max_attempts: int = 5,
    env: TabletopEnv | None = None,
) -> Demos:
    """Runs all M expert episodes in one batched simulation; failed ones are recollected (up to
    `max_attempts` in all, each attempt a fresh placement and expert seed) and attempts counted."""
    nominal = check_conditions(conditions)
    if sigma < 0 or not np.isfinite(sigma):
        raise ValueError(f"sigma: {sigma} must be a finite number >= 0")
    m = len(nominal)
    env = (
        env
        if env is not None and env.nworld == m
        else TabletopEnv(task, m, device=device, backend=backend)
    )
    out = {k: None for k in ("obs", "actions", "lengths", "placed", "success")}
    attempts = np.zeros(m, dtype=np.int64)
    todo = np.arange(m)
    for attempt in range(max_attempts):
        rng = np.random.default_rng(_seed("collect", task, seed, attempt))
        placed = nominal.copy()
        placed[todo] = jitter(nominal[todo], sigma, rng)
        obs, acts, lengths, success = rollout_expert(
            env, placed, sigma, _seed("expert", task, seed, attempt)
        )
        if out["obs"] is None:
            out = {
                "obs": obs,
                "actions": acts,
                "lengths": lengths,
                "placed": placed,
                "success": success,
            }
        else:
            for key, val in (
                ("obs", obs),
                ("actions", acts),
                ("lengths", lengths),
                ("placed", placed),
                ("success", success),
            ):
                out[key][todo] = val[todo]
        attempts[todo] += 1
        todo = np.nonzero(~out["success"])[0]
        if not len(todo):
            break
    t = int(out["lengths"].max())
    meta = {"task": task, "sigma": sigma, "seed": seed, "backend": env.physics.name,
            "control_hz": env.control_hz, "obs_layout": [list(x) for x in OBS_LAYOUT]}  # fmt: skip
    return Demos(
        out["obs"][:, :t], out["actions"][:, :t], out["lengths"].astype(np.int64), nominal,
        out["placed"], out["success"].astype(bool), attempts, meta,
    )  # fmt: skip
