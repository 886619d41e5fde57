"""Batched camera frames by MuJoCo Warp's ray tracer, for both physics backends.

`Renderer` owns a MuJoCo Warp render context for W worlds of one (Model, Data) pair and turns
its packed output into torch views on the same device:
    images  (W, n_cam, S, S, 3) uint8, rgb; row 0 is the top of the image
    depth   (W, n_cam, S, S) float32, distance (m) along the camera's optical axis, 0 where a
            ray hits nothing (only when asked for)
`render` is refit + trace + unpack, all Warp launches without host reads, so a CUDA graph
capture of the physics step can hold it.
"""

from __future__ import annotations

from numbers import Integral

import mujoco
import mujoco_warp as mjw
import warp as wp

IMAGE_SIZES = (8, 256)
"""Smallest and largest image side (pixels): below 8 the object is under a pixel, above 256 a
thousand worlds' frames no longer fit a GPU next to the physics."""


@wp.kernel
def _rgb_to_uint8(
    # In:
    packed_in: wp.array2d[wp.uint32],
    # Out:
    rgb_out: wp.array3d[wp.uint8],
):
    worldid, pixelid = wp.tid()
    # The tracer packs each pixel as ARGB in one uint32: 8-bit channels already, so the bytes are
    # moved, never rounded through floats.
    val = packed_in[worldid, pixelid]
    rgb_out[worldid, pixelid, 0] = wp.uint8((val >> wp.uint32(16)) & wp.uint32(0xFF))
    rgb_out[worldid, pixelid, 1] = wp.uint8((val >> wp.uint32(8)) & wp.uint32(0xFF))
    rgb_out[worldid, pixelid, 2] = wp.uint8(val & wp.uint32(0xFF))


def check_cameras(mjm: mujoco.MjModel, cameras, image_size: int) -> tuple[str, ...]:
    """Validates camera names against the model and the image side; returns the names."""
    cameras = (cameras,) if isinstance(cameras, str) else tuple(cameras)
    known = [mjm.camera(i).name for i in range(mjm.ncam)]
    unknown = [c for c in cameras if c not in known]
    if unknown:
        raise ValueError(f"cameras: unknown camera {unknown[0]!r}; use some of {', '.join(known)}")
    if len(set(cameras)) != len(cameras):
        raise ValueError(f"cameras: {cameras} names a camera twice; name each once")
    lo, hi = IMAGE_SIZES
    if not isinstance(image_size, Integral) or not lo <= image_size <= hi:
        raise ValueError(f"image_size: {image_size!r} must be an integer in [{lo}, {hi}] (pixels)")
    return cameras


class Renderer:
    """Frames of `cameras` (names in mjm) at S x S pixels for every world of (m, d), made on the
    current Warp device (create it inside the owner's wp.ScopedDevice)."""

    def __init__(
        self,
        mjm: mujoco.MjModel,
        m: mjw.Model,
        d: mjw.Data,
        cameras: tuple[str, ...],
        image_size: int,
        depth: bool = False,
    ):
        self.cameras = check_cameras(mjm, cameras, image_size)
        self.m, self.d = m, d
        w, n, s = d.nworld, len(self.cameras), image_size
        self.rc = mjw.create_render_context(
            mjm,
            nworld=w,
            cam_res=(s, s),
            render_rgb=True,
            render_depth=depth,
            cam_active=list(self.cameras),
            # The scene has no textures; skipping them spares the texture sampling branch.
            use_textures=False,
        )
        self._rgb = wp.zeros((w, n * s * s, 3), dtype=wp.uint8)
        # Equal resolutions lay the cameras out back to back, camera c at c*S*S (rgb_adr).
        self.images = wp.to_torch(self._rgb).view(w, n, s, s, 3)
        self.depth = wp.to_torch(self.rc.depth_data).view(w, n, s, s) if depth else None

    def render(self) -> None:
        """Traces the current geom, camera and light poses of d into `images` (and `depth`)."""
        mjw.refit_bvh(self.m, self.d, self.rc)
        mjw.render(self.m, self.d, self.rc)
        wp.launch(
            _rgb_to_uint8,
            dim=self.rc.rgb_data.shape,
            inputs=[self.rc.rgb_data],
            outputs=[self._rgb],
        )
