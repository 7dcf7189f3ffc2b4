import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from demogen_gym.data import keys
from demogen_gym.geometry.camera import CameraSpec, backproject, look_at_matrix, project
from demogen_gym.geometry.pointcloud import Bounds, crop_mask, dbscan_inlier_mask, farthest_point_sample
from demogen_gym.wrappers import BackprojectDepth, CropPointCloud, FilterPointCloudOutliers, SamplePointCloud
from tests.testing_env import DepthSceneEnv, cube_on_plate_scene


def test_backproject_inverts_project():
    cam = CameraSpec(position=(0.4, 1.2, 0.7), lookat=(0, 0.6, 0.05), width=40, height=30)
    K, T = cam.intrinsics, cam.extrinsics
    # Pixel centres at known depths must come back as the world points that project there.
    depth = np.random.default_rng(0).uniform(0.5, 1.5, (30, 40)).astype(np.float32)
    pts = backproject(depth, K, T)
    uv, z = project(pts, K, T)
    v, u = np.mgrid[0:30, 0:40]
    np.testing.assert_allclose(uv[:, 0], u.reshape(-1) + 0.5, atol=1e-3)
    np.testing.assert_allclose(uv[:, 1], v.reshape(-1) + 0.5, atol=1e-3)
    np.testing.assert_allclose(z, depth.reshape(-1), rtol=1e-5)


def test_look_at_points_the_optical_axis_at_the_target():
    cam = CameraSpec(position=(1.0, 1.0, 1.0), lookat=(0.0, 0.5, 0.0))
    R = look_at_matrix(cam.position, cam.lookat)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    forward = -R[:, 2]
    target = np.subtract(cam.lookat, cam.position)
    np.testing.assert_allclose(forward, target / np.linalg.norm(target), atol=1e-12)
    uv, _ = project(np.array([cam.lookat]), cam.intrinsics, cam.extrinsics)
    np.testing.assert_allclose(uv[0], [cam.width / 2, cam.height / 2], atol=1e-9)


def test_crop_and_nonfinite():
    pts = np.array([[0, 0, 0.5], [0, 0, -0.1], [2, 0, 0.5], [np.nan, 0, 0.5]], np.float32)
    assert crop_mask(pts, Bounds((-1, -1, 0), (1, 1, 1))).tolist() == [True, False, False, False]
    with pytest.raises(ValueError, match="below high"):
        Bounds((0, 0, 1), (1, 1, 0))


def test_dbscan_drops_isolated_points():
    rng = np.random.default_rng(0)
    blob = rng.normal(0, 0.01, (300, 3))
    outliers = np.array([[0.5, 0.5, 0.5], [-0.4, 0.3, 0.2]])
    mask = dbscan_inlier_mask(np.concatenate([blob, outliers]), eps=0.02, min_points=5)
    assert mask[:300].mean() > 0.95 and not mask[300:].any()
    mask_voxel = dbscan_inlier_mask(np.concatenate([blob, outliers]), eps=0.02, min_points=3, voxel_size=0.005)
    assert not mask_voxel[300:].any()


def test_fps_spreads_points_and_pads():
    rng = np.random.default_rng(0)
    pts = np.concatenate([rng.normal(0, 0.001, (1000, 3)), [[1, 0, 0], [0, 1, 0], [0, 0, 1]]])
    idx = farthest_point_sample(pts, 4)
    assert len(set(idx.tolist())) == 4 and {1000, 1001, 1002} <= set(idx.tolist())
    np.testing.assert_array_equal(idx, farthest_point_sample(pts, 4))  # deterministic
    pad = farthest_point_sample(pts[:3], 8)
    assert len(pad) == 8 and set(pad.tolist()) == {0, 1, 2}
    with pytest.raises(ValueError, match="empty"):
        farthest_point_sample(np.zeros((0, 3)), 4)
    # Fewer candidates than fpsample's default tree has leaves (32): still n distinct farthest points.
    few = farthest_point_sample(pts[997:], 4)
    assert len(set(few.tolist())) == 4 and {3, 4, 5} <= set(few.tolist())
    assert len(set(farthest_point_sample(pts[:2], 1).tolist())) == 1


def test_wrapper_stack_geometry_and_check_env():
    pts, labels = cube_on_plate_scene()
    env = DepthSceneEnv(pts, labels, rgb=True)
    w1 = BackprojectDepth(env)
    obs, _ = w1.reset(seed=0)
    assert obs[keys.POINT_CLOUD].shape == (48 * 64, 6) and keys.DEPTH not in obs
    valid = obs[keys.POINT_MASK].astype(bool)
    xyz, lab = obs[keys.POINT_CLOUD][valid, :3], obs[keys.POINT_LABELS][valid]
    # Every back-projected pixel lies on the scene surface it was rendered from.
    assert np.all(np.abs(xyz[lab == 0, 2]) < 1e-4)
    assert np.all(np.abs(xyz[lab == 1, 2] - 0.04) < 1e-4)
    # x-y sit at pixel centres: within the cube plus one pixel's footprint (depth / f).
    pixel = 0.96 / env.camera_intrinsics[0, 0]
    assert np.all(np.abs(xyz[lab == 1, :2]) < 0.02 + pixel)
    w2 = CropPointCloud(w1, (-1, -1, 0.01), (1, 1, 1))
    obs2, _ = w2.reset(seed=0)
    assert set(obs2[keys.POINT_LABELS][obs2[keys.POINT_MASK].astype(bool)].tolist()) == {1}
    w3 = SamplePointCloud(FilterPointCloudOutliers(w2, eps=0.05, min_points=3, voxel_size=None), 64)
    obs3, _ = w3.reset(seed=0)
    assert obs3[keys.POINT_CLOUD].shape == (64, 6) and obs3[keys.POINT_LABELS].shape == (64,)
    assert np.all(obs3[keys.POINT_LABELS] == 1) and np.all(np.abs(obs3[keys.POINT_CLOUD][:, 2] - 0.04) < 1e-4)
    for wrapped in (w1, w2, w3):
        check_env(wrapped, skip_render_check=True)


def test_each_wrapper_alone_names_what_it_needs():
    env = DepthSceneEnv(*cube_on_plate_scene())
    with pytest.raises(ValueError, match="point_mask"):
        CropPointCloud(env, (-1, -1, 0), (1, 1, 1))
    with pytest.raises(ValueError, match="point_mask"):
        SamplePointCloud(env, 16)
    with pytest.raises(ValueError, match="num_points must be a positive integer"):
        SamplePointCloud(BackprojectDepth(env), 0)
