"""sim/ frames: cameras in the scene, rendering in both backends against C MuJoCo's ray caster,
recording, the npz chunks, and what a policy sees. Real rendering on Warp's CPU device."""

import re

import mujoco
import numpy as np
import pytest
import torch

from sim.dataset import Demos, collect, image_key
from sim.env import OBS_DIM, TabletopEnv, make_model
from sim.evaluate import rollout_policy
from sim.model import compile_xml, scene_xml
from sim.physics import MujocoPhysics
from sim.tasks import get_task

S = 32
"""Side of the test images: the 4 cm cube spans about 2 pixels of the front camera here."""
A, B = (0.47, -0.12), (0.63, 0.10)
"""Two object positions (m) inside P, far enough apart that their pixels do not overlap."""
BOTH = ("front", "wrist")


def _pixel(point, cam_pos, cam_mat, fovy_deg, size) -> np.ndarray:
    """(column, row) of a world point in the renderer's pinhole image, continuous pixel units
    (pixel i covers [i, i + 1)); the camera looks along its -z, image up is its +y."""
    local = cam_mat.T @ (np.asarray(point) - cam_pos)
    f = 0.5 * size / np.tan(np.deg2rad(fovy_deg) / 2)
    return np.array([0.5 * size + f * local[0] / -local[2], 0.5 * size - f * local[1] / -local[2]])


def _pixel_rays(fovy_deg, size) -> np.ndarray:
    """(S, S, 3) unit ray directions in the camera frame through each pixel centre, row-major
    from the image top, as the renderer's pinhole model builds them (render_util.compute_ray)."""
    half = np.tan(np.deg2rad(fovy_deg) / 2)
    c = (np.arange(size) + 0.5) / size
    x = -half + 2 * half * c
    y = half - 2 * half * c
    d = np.stack(np.broadcast_arrays(x[None, :], y[:, None], -np.ones((size, size))), -1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _arm_and_object(mjm, points) -> torch.Tensor:
    """(len(points), nq) qpos: the home arm and the object at rest at each (x, y)."""
    env_qpos = mjm.key("home").qpos.copy()
    rows = np.repeat(env_qpos[None], len(points), 0)
    rows[:, 9:11] = points
    return torch.as_tensor(rows)


def test_scene_has_both_cameras_and_they_change_no_physics():
    task = get_task("stack")
    xml = scene_xml(task.name, task.fixtures, task.object_xml, task.object_qpos)
    bare = re.sub(r"<camera [^>]*/>", "", xml)
    with_cams, without = compile_xml(xml), compile_xml(bare)
    assert with_cams.ncam == 2 and without.ncam == 0
    assert with_cams.camera("wrist").bodyid[0] == with_cams.body("hand").id
    runs = []
    for m in (with_cams, without):
        d = mujoco.MjData(m)
        mujoco.mj_resetDataKeyframe(m, d, 0)
        d.ctrl[2] += 0.3
        mujoco.mj_step(m, d, nstep=200)
        runs.append(d.qpos.copy())
    np.testing.assert_array_equal(*runs)


def test_front_frame_changes_only_where_the_object_moved():
    env = TabletopEnv("stack", 2, cameras=BOTH, image_size=S)
    env.reset(np.array([A, A]))
    before = env.images().clone()
    assert before.shape == (2, 2, S, S, 3) and before.dtype == torch.uint8
    torch.testing.assert_close(before[0], before[1], rtol=0, atol=0)
    env.reset(np.array([B]), world_ids=[1])
    after = env.images()
    torch.testing.assert_close(after[0], before[0], rtol=0, atol=0)
    changed = (after[1, 0] != before[1, 0]).any(-1).numpy()
    d = env.physics.datas[1]
    cam = env.mjm.camera("front").id
    pose = d.cam_xpos[cam], d.cam_xmat[cam].reshape(3, 3), env.mjm.cam_fovy[cam]
    centres = [_pixel([*p, 0.02], *pose, S) for p in (A, B)]
    rows, cols = np.nonzero(changed)
    assert len(rows) >= 2
    for c in centres:  # the object's own pixel changed at both places
        assert changed[int(c[1]), int(c[0])]
    # Every changed pixel centre lies within 2.5 pixels of one projected object centre.
    px = np.stack([cols + 0.5, rows + 0.5], 1)
    near = np.min([np.linalg.norm(px - c, axis=1) for c in centres], axis=0)
    assert near.max() < 2.5
    # The object is red on a tan table: its pixel at B is clearly red.
    img = after[1, 0].numpy().astype(int)
    at_b = img[int(centres[1][1]), int(centres[1][0])]
    assert at_b[0] > at_b[1] + 60 and at_b[0] > at_b[2] + 60


@pytest.mark.parametrize("camera", BOTH)
def test_depth_matches_c_mujoco_ray_casts(camera):
    """Per pixel, the renderer's depth equals mj_ray's hit distance along the same ray projected
    on the optical axis. Tolerance 0.1 mm: the tracer intersects in float32 (relative error
    ~1e-6, a few micrometres at these 0.1-2 m ranges; 4 um measured) while a ray one pixel off
    moves its hit on the tilted table by centimetres, and a pose off by 0.1 mm is caught."""
    mjm = make_model(get_task("stack"))
    phys = MujocoPhysics(mjm, 2, 10, cameras=(camera,), image_size=S, depth=True)
    qpos = _arm_and_object(mjm, np.array([A, B]))
    qpos[1, 0] = 0.3  # world 1 turns the arm, so the wrist camera sees another scene
    phys.reset(torch.arange(2), qpos)
    cam = mjm.camera(camera).id
    rays = _pixel_rays(mjm.cam_fovy[cam], S).reshape(-1, 3)
    znear = mjm.vis.map.znear * mjm.stat.extent
    geomid = np.zeros(1, np.int32)
    for w, d in enumerate(phys.datas):
        pos, mat = d.cam_xpos[cam], d.cam_xmat[cam].reshape(3, 3)
        dist = np.array([mujoco.mj_ray(mjm, d, pos, mat @ r, None, 1, -1, geomid) for r in rays])
        # mj_ray measures from the camera; the tracer starts on the near plane and misses what
        # lies in front of it.
        oracle = np.where(dist >= 0, dist * -rays[:, 2], 0.0)
        oracle[oracle < znear] = 0.0
        depth = phys.depth[w, 0].numpy().reshape(-1)
        both = (oracle > 0) & (depth > 0)
        assert both.mean() > 0.9, "most rays hit the table or the robot"
        assert (depth > 0).sum() == both.sum() == (oracle > 0).sum()
        np.testing.assert_allclose(depth[both], oracle[both], atol=1e-4, rtol=0)


def test_both_backends_render_one_state_alike():
    """Same state, same frames: both render with MuJoCo Warp, C MuJoCo's through a kinematics
    mirror fed its qpos, so the images agree bit for bit after a reset."""
    frames = []
    for backend in ("warp", "mujoco"):
        env = TabletopEnv("stack", 2, backend=backend, cameras=BOTH, image_size=S)
        env.reset(np.array([A, B]))
        frames.append(env.images().numpy().copy())
    np.testing.assert_array_equal(*frames)


@pytest.fixture(scope="module")
def demos_with_frames():
    conditions = np.array([A, B])
    return [
        collect("stack", conditions, 0.5, seed=3, cameras=BOTH, image_size=16) for _ in range(2)
    ]


def test_collect_records_frames_deterministically_and_changes_no_obs(demos_with_frames):
    demos, again = demos_with_frames
    m, t = len(demos), demos.obs.shape[1]
    assert demos.images.shape == (m, t, 2, 16, 16, 3) and demos.images.dtype == np.uint8
    assert demos.meta["cameras"] == list(BOTH) and demos.meta["image_size"] == 16
    np.testing.assert_array_equal(demos.images, again.images)
    for i, n in enumerate(demos.lengths):
        assert not demos.images[i, n:].any() and demos.images[i, n - 1].any()
    # The first frame is the reset state: an env reset at the same placement renders it again.
    env = TabletopEnv("stack", m, cameras=BOTH, image_size=16)
    env.reset(demos.placed)
    np.testing.assert_array_equal(demos.images[:, 0], env.images().numpy())
    # Rendering touches no physics: the same collection without cameras has equal obs and
    # actions, and no frames.
    plain = collect("stack", np.array([A, B]), 0.5, seed=3)
    assert plain.images is None and "cameras" not in plain.meta
    np.testing.assert_array_equal(plain.obs, demos.obs)
    np.testing.assert_array_equal(plain.actions, demos.actions)


def test_frames_round_trip_in_per_episode_chunks(demos_with_frames, tmp_path):
    demos = demos_with_frames[0]
    path = tmp_path / "demos.npz"
    demos.save(path)
    back = Demos.load(path)
    np.testing.assert_array_equal(back.images, demos.images)
    assert back.meta == demos.meta
    with np.load(path) as f:  # numpy alone reads one episode
        assert sorted(k for k in f if k.startswith("images")) == ["images_00000", "images_00001"]
        one = f[image_key(1)]
    assert one.shape == (demos.lengths[1], 2, 16, 16, 3) and one.dtype == np.uint8
    np.testing.assert_array_equal(one, demos.images[1, : demos.lengths[1]])
    sub = demos.subset([1])
    np.testing.assert_array_equal(sub.images, demos.images[1:, : demos.lengths[1]])


def test_demos_without_frames_save_the_old_members(tmp_path):
    demos = collect("stack", np.array([A]), 0.0, seed=0)
    assert demos.images is None and demos.subset([0]).images is None
    demos.save(tmp_path / "d.npz")
    with np.load(tmp_path / "d.npz") as f:
        members = {k: f[k] for k in f}
    assert set(members) == {"obs", "actions", "lengths", "conditions", "placed", "success",
                            "attempts", "meta", "final"}  # fmt: skip
    loaded = Demos.load(tmp_path / "d.npz")
    assert loaded.images is None
    np.testing.assert_array_equal(loaded.final, demos.final)
    # A file written before the final positions were recorded still loads, without them.
    del members["final"]
    np.savez_compressed(tmp_path / "old.npz", **members)
    assert Demos.load(tmp_path / "old.npz").final is None


def test_policy_sees_obs_then_flattened_frames():
    env = TabletopEnv("stack", 2, cameras=BOTH, image_size=16)
    seen = []

    def policy(x):
        seen.append((x.clone(), env.observe(), env.images().clone()))
        return torch.zeros(2, 8, 7)

    rollout_policy(env, policy, np.array([A, B]), actions_per_chunk=8)
    x, obs, images = seen[0]
    assert x.shape == (2, OBS_DIM + 2 * 16 * 16 * 3) and x.dtype == torch.float32
    torch.testing.assert_close(x[:, :OBS_DIM], obs, rtol=0, atol=0)
    torch.testing.assert_close(x[:, OBS_DIM:].view(2, 2, 16, 16, 3), images.float())
    assert x[:, OBS_DIM:].max() > 1, "pixels are 0..255, not rescaled"
    # A later call sees the frames of its own step.
    assert len(seen) > 1
    x_last, _, images_last = seen[-1]
    torch.testing.assert_close(x_last[:, OBS_DIM:].view(2, 2, 16, 16, 3), images_last.float())


def test_bad_camera_settings_raise_naming_the_field():
    with pytest.raises(ValueError, match=r"cameras: unknown camera 'top'.*front, wrist"):
        TabletopEnv("stack", 1, cameras=("top",))
    with pytest.raises(ValueError, match="cameras: .* twice"):
        TabletopEnv("stack", 1, cameras=("front", "front"))
    for size in (4, 512, 16.5):
        with pytest.raises(ValueError, match=r"image_size: .* \[8, 256\]"):
            TabletopEnv("stack", 1, cameras=("front",), image_size=size)
    env = TabletopEnv("stack", 1)
    assert env.physics.images is None and env.cameras == ()
    with pytest.raises(ValueError, match="cameras: this env renders no cameras"):
        env.images()
