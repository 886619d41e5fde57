"""Batched physics backends behind one small interface, with torch views of their state.

`WarpPhysics` (the default, and the only one on CUDA) owns a MuJoCo Warp model and W worlds:
put_model / put_data once, the substep loop plus the TCP Jacobian captured in one CUDA graph and
replayed, state exposed as zero-copy torch views of the Warp arrays.

`MujocoPhysics` runs the same worlds in C MuJoCo, one MjData per world stepped by a small
thread pool (mj_step releases the GIL). On a CPU machine it is much faster than Warp's CPU
device, whose per-kernel launch cost dominates at the tens of worlds tests and small sweeps use.
Both expose: qpos (W, nq), qvel (W, nv), ctrl (W, nu), site_xpos (W, nsite, 3),
site_xmat (W, nsite, 9 or 3x3), jacp / jacr (W, 3, nv) of the TCP, and step / forward / reset.

Cameras (optional, `cameras=(names), image_size=S`): `images` (W, n_cam, S, S, 3) uint8 holds
the frames of the current state, rendered by MuJoCo Warp's ray tracer (sim.render) after every
step, forward and reset; `depth=True` adds `depth` (W, n_cam, S, S) float32 (m). The frames show
the kinematics the observations read: those of the last physics substep's start, 5 ms behind
qpos (mj_step and mjw.step both integrate after their kinematics). Without cameras `images` and
`depth` are None and nothing else changes.
"""

from __future__ import annotations

import contextlib
import os
from concurrent.futures import ThreadPoolExecutor

import mujoco
import mujoco_warp as mjw
import numpy as np
import torch
import warp as wp

from core.graphs import CUDA_GRAPH
from sim.model import HOME_QPOS
from sim.render import Renderer
from sim.rotations import quat_to_mat

NCONMAX = 48
"""Contacts per world: pads-object, pads-table and object-table/fixture boxes give at most ~30."""
NJMAX = 4 * NCONMAX + 16
"""Constraint rows per world: 4 per pyramidal condim-3 contact, plus equality and limits."""
SOLVER_LIMITS = mjw.OverflowType.ITERATIONS | mjw.OverflowType.LS_ITERATIONS
"""Overflow bits that only say the solver or its line search stopped at its iteration cap: the
step is less converged, not missing contacts (C MuJoCo merely warns). They neither raise nor
print; every other bit means dropped contacts or constraint rows."""


@wp.kernel
def _tcp_point(
    # Data in:
    site_xpos_in: wp.array2d[wp.vec3],
    # In:
    site: int,
    body: int,
    # Out:
    point_out: wp.array[wp.vec3],
    body_out: wp.array[int],
):
    worldid = wp.tid()
    point_out[worldid] = site_xpos_in[worldid, site]
    body_out[worldid] = body


class WarpPhysics:
    """W worlds of one MjModel in MuJoCo Warp on `device` ('cpu' or 'cuda[:i]')."""

    name = "warp"

    def __init__(
        self,
        mjm: mujoco.MjModel,
        nworld: int,
        substeps: int,
        device: str = "cpu",
        cameras: tuple[str, ...] = (),
        image_size: int = 64,
        depth: bool = False,
    ):
        self.mjm, self.nworld, self.substeps = mjm, nworld, substeps
        self.wp_device = wp.get_device("cpu" if device == "cpu" else device)
        self.torch_device = torch.device("cpu" if device == "cpu" else device)
        mjd = mujoco.MjData(mjm)
        mujoco.mj_resetDataKeyframe(mjm, mjd, 0)
        mujoco.mj_forward(mjm, mjd)
        self._tcp_site = mjm.site("tcp").id
        self._hand_body = mjm.body("hand").id
        with wp.ScopedDevice(self.wp_device):
            self.m = mjw.put_model(mjm)
            self.m.opt.warn_overflow &= ~SOLVER_LIMITS
            self.d = mjw.put_data(mjm, mjd, nworld=nworld, nconmax=NCONMAX, njmax=NJMAX)
            self._point = wp.zeros(nworld, dtype=wp.vec3)
            self._body = wp.zeros(nworld, dtype=int)
            self._jacp = wp.zeros((nworld, 3, mjm.nv), dtype=float)
            self._jacr = wp.zeros((nworld, 3, mjm.nv), dtype=float)
            # Same device, model and data as the physics: the frames need no copy of the state.
            self._renderer = (
                Renderer(mjm, self.m, self.d, cameras, image_size, depth) if cameras else None
            )
        self.images = self._renderer.images if self._renderer else None
        self.depth = self._renderer.depth if self._renderer else None
        t = wp.to_torch
        self.qpos, self.qvel, self.ctrl = t(self.d.qpos), t(self.d.qvel), t(self.d.ctrl)
        self.site_xpos = t(self.d.site_xpos)
        # mujoco-warp 4.1 keeps site orientations as quaternions only (Data.site_xquat).
        self._site_xmat = t(self.d.site_xmat) if hasattr(self.d, "site_xmat") else None
        self._site_xquat = t(self.d.site_xquat) if self._site_xmat is None else None
        self.jacp, self.jacr = t(self._jacp), t(self._jacr)
        self._graph = None
        # Warp runs on a stream it created: torch's default stream is CUDA's legacy stream, which
        # cannot be captured (Warp raises "unknown stream" at capture_begin).
        self._stream = wp.Stream(self.wp_device) if self.wp_device.is_cuda else None
        self._torch_stream = wp.stream_to_torch(self._stream) if self._stream else None
        self.forward()

    @property
    def site_xmat(self) -> torch.Tensor:
        """(W, nsite, 3, 3) site orientations: a view of the Warp array before 4.1, after it
        computed from the quaternions on each read."""
        return self._site_xmat if self._site_xmat is not None else quat_to_mat(self._site_xquat)

    @contextlib.contextmanager
    def _scope(self):
        """Warp work on this device; on CUDA ordered after and before torch's current stream by
        events, so torch's writes of ctrl and reads of qpos need no host synchronisation."""
        if self._stream is None:
            with wp.ScopedDevice(self.wp_device):
                yield
            return
        torch_stream = torch.cuda.current_stream(self.torch_device)
        self._torch_stream.wait_stream(torch_stream)
        with wp.ScopedStream(self._stream):
            yield
        torch_stream.wait_stream(self._torch_stream)

    def _control_period(self):
        for _ in range(self.substeps):
            mjw.step(self.m, self.d)
        self._jac()
        self._render()

    def _render(self):
        if self._renderer is not None:
            self._renderer.render()

    def _jac(self):
        # Kinematics of the last substep: the Jacobian lags the state by one 5 ms step, like the
        # observations, which keeps both consistent.
        wp.launch(
            _tcp_point,
            dim=self.nworld,
            inputs=[self.d.site_xpos, self._tcp_site, self._hand_body],
            outputs=[self._point, self._body],
        )
        mjw.jac(self.m, self.d, self._jacp, self._jacr, self._point, self._body)

    def step(self, finished: torch.Tensor | None = None):
        """Advances every world by `substeps` physics steps with the current ctrl (and renders
        the cameras, inside the same graph on CUDA). `finished` is ignored: one batch of kernels
        steps every world at the same cost."""
        with self._scope():
            if self._graph is not None:
                wp.capture_launch(self._graph)
                return
            # The first step runs kernel by kernel, which loads every module before the capture
            # (a capture only records: the graph's first replay is the second step).
            self._control_period()
            if self.wp_device.is_cuda and CUDA_GRAPH:
                with wp.ScopedCapture() as capture:
                    self._control_period()
                self._graph = capture.graph

    def render(self):
        """Renders the frames of the current state again (step, forward and reset already do)."""
        with self._scope():
            self._render()

    @property
    def graph_captured(self) -> bool:
        """Whether `step` replays a CUDA graph (true on CUDA after the first step)."""
        return self._graph is not None

    def forward(self):
        """Recomputes derived quantities (positions, Jacobian, frames) after the state was written."""
        with self._scope():
            mjw.forward(self.m, self.d)
            self._jac()
            self._render()

    def reset(self, world_ids: torch.Tensor, qpos: torch.Tensor):
        """Resets `world_ids` to `qpos` (len(ids), nq) at rest with the home control."""
        mask = torch.zeros(self.nworld, dtype=torch.bool, device=self.torch_device)
        mask[world_ids] = True
        with self._scope():
            mjw.reset_data(self.m, self.d, wp.from_torch(mask))
        self.qpos[world_ids] = qpos.to(self.qpos.dtype)
        self.qvel[world_ids] = 0.0
        home = torch.tensor(HOME_QPOS, dtype=self.ctrl.dtype, device=self.torch_device)
        self.ctrl[world_ids, :7] = home
        self.ctrl[world_ids, 7] = 0.04
        self.forward()

    @property
    def overflow_flags(self) -> torch.Tensor:
        """(W,) int32 mujoco_warp OverflowType bits raised in each world since its reset."""
        return wp.to_torch(self.d.overflow)

    def check_overflow(self):
        """Raises if any world dropped contacts or constraints since the last reset."""
        flags = self.overflow_flags & ~int(SOLVER_LIMITS)
        bad = torch.nonzero(flags).flatten()
        if bad.numel():
            raise RuntimeError(
                f"physics overflow (OverflowType bits {int(flags[bad[0]])}) in {bad.numel()} world(s): "
                f"raise NCONMAX/NJMAX in sim/physics.py"
            )


class MujocoPhysics:
    """W worlds of one MjModel in C MuJoCo (CPU only), same interface as WarpPhysics."""

    name = "mujoco"
    graph_captured = False

    def __init__(
        self,
        mjm: mujoco.MjModel,
        nworld: int,
        substeps: int,
        device: str = "cpu",
        cameras: tuple[str, ...] = (),
        image_size: int = 64,
        depth: bool = False,
    ):
        if device != "cpu":
            raise ValueError(f"device: the 'mujoco' backend runs on the CPU only, not {device!r}")
        self.mjm, self.nworld, self.substeps = mjm, nworld, substeps
        self.torch_device = torch.device("cpu")
        self.datas = [mujoco.MjData(mjm) for _ in range(nworld)]
        for d in self.datas:
            mujoco.mj_resetDataKeyframe(mjm, d, 0)
        self._tcp_site = mjm.site("tcp").id
        f64 = np.float64
        self._np = {
            "qpos": np.zeros((nworld, mjm.nq), f64),
            "qvel": np.zeros((nworld, mjm.nv), f64),
            "ctrl": np.zeros((nworld, mjm.nu), f64),
            "site_xpos": np.zeros((nworld, mjm.nsite, 3), f64),
            "site_xmat": np.zeros((nworld, mjm.nsite, 9), f64),
            "jacp": np.zeros((nworld, 3, mjm.nv), f64),
            "jacr": np.zeros((nworld, 3, mjm.nv), f64),
        }
        for key, arr in self._np.items():
            setattr(self, key, torch.from_numpy(arr))
        self._pool = ThreadPoolExecutor(max(1, min(nworld, os.cpu_count() or 1)))
        self._mirror = (
            _WarpMirror(mjm, self.datas[0], nworld, cameras, image_size, depth) if cameras else None
        )
        self.images = self._mirror.renderer.images if self._mirror else None
        self.depth = self._mirror.renderer.depth if self._mirror else None
        self.forward()

    def _pull(self, i: int):
        d, a = self.datas[i], self._np
        a["qpos"][i], a["qvel"][i] = d.qpos, d.qvel
        a["site_xpos"][i], a["site_xmat"][i] = d.site_xpos, d.site_xmat
        mujoco.mj_jacSite(self.mjm, d, a["jacp"][i], a["jacr"][i], self._tcp_site)

    def _step_chunk(self, ids):
        for i in ids:
            d = self.datas[i]
            d.ctrl[:] = self._np["ctrl"][i]
            if self._mirror is None:
                mujoco.mj_step(self.mjm, d, nstep=self.substeps)
            else:
                # The frame shows the last substep's start, whose kinematics the observation
                # reads; mj_step(nstep=n) is n single steps, so the split changes no state.
                if self.substeps > 1:
                    mujoco.mj_step(self.mjm, d, nstep=self.substeps - 1)
                self._mirror.qpos[i] = d.qpos
                mujoco.mj_step(self.mjm, d)
            self._pull(i)

    def step(self, finished: torch.Tensor | None = None):
        """Advances every world but those `finished` (W,) bool marks (episodes whose outcome is
        latched: nothing reads their state again before a reset), which keep their state."""
        ids = np.arange(self.nworld) if finished is None else np.flatnonzero(~finished.numpy())
        list(self._pool.map(self._step_chunk, np.array_split(ids, self._pool._max_workers)))
        self.render()

    def forward(self):
        for i, d in enumerate(self.datas):
            d.ctrl[:] = self._np["ctrl"][i]
            mujoco.mj_forward(self.mjm, d)
            self._pull(i)
        if self._mirror is not None:
            self._mirror.qpos[:] = self._np["qpos"]
        self.render()

    def render(self):
        """Renders the frames of the current state again (step, forward and reset already do)."""
        if self._mirror is not None:
            self._mirror.render()

    def reset(self, world_ids: torch.Tensor, qpos: torch.Tensor):
        for row, i in enumerate(world_ids.tolist()):
            d = self.datas[i]
            mujoco.mj_resetData(self.mjm, d)
            d.qpos[:] = qpos[row].numpy()
            self._np["ctrl"][i, :7] = HOME_QPOS
            self._np["ctrl"][i, 7] = 0.04
        self.forward()

    def check_overflow(self):
        """C MuJoCo grows its arena as needed; only a full arena drops contacts, and it warns."""
        for d in self.datas:
            if d.warning[mujoco.mjtWarning.mjWARN_CONTACTFULL].number:
                raise RuntimeError("physics overflow: the MuJoCo arena filled; raise <size memory>")


class _WarpMirror:
    """MuJoCo Warp on the CPU device for C MuJoCo's W worlds, kinematics only: the owner writes
    qpos (W, nq) float64, `render` poses every geom, camera and light from it and traces."""

    def __init__(self, mjm: mujoco.MjModel, mjd: mujoco.MjData, nworld, cameras, image_size, depth):
        self.qpos = np.zeros((nworld, mjm.nq))
        self._device = wp.get_device("cpu")
        with wp.ScopedDevice(self._device):
            self.m = mjw.put_model(mjm)
            # No contacts or constraint rows are ever made here: the smallest buffers do.
            self.d = mjw.put_data(mjm, mjd, nworld=nworld, nconmax=1, njmax=1)
            self.renderer = Renderer(mjm, self.m, self.d, cameras, image_size, depth)
        self._qpos = wp.to_torch(self.d.qpos)

    def render(self):
        self._qpos.copy_(torch.from_numpy(self.qpos))
        with wp.ScopedDevice(self._device):
            mjw.kinematics(self.m, self.d)
            mjw.camlight(self.m, self.d)
            self.renderer.render()


BACKENDS = {"warp": WarpPhysics, "mujoco": MujocoPhysics}


def default_backend(device: str) -> str:
    """MuJoCo Warp wherever CUDA is; C MuJoCo on a CPU unless ANCHORSWEEP_BACKEND says warp."""
    if device != "cpu":
        return "warp"
    return os.environ.get("ANCHORSWEEP_BACKEND", "mujoco")


def make_physics(
    mjm: mujoco.MjModel,
    nworld: int,
    substeps: int,
    device: str,
    backend: str | None,
    cameras: tuple[str, ...] = (),
    image_size: int = 64,
    depth: bool = False,
):
    backend = backend or default_backend(device)
    if backend not in BACKENDS:
        raise ValueError(
            f"backend: unknown physics backend {backend!r}; use one of {', '.join(BACKENDS)}"
        )
    return BACKENDS[backend](mjm, nworld, substeps, device, cameras, image_size, depth)
