"""pipeline.geometry: hand-built rotations, Euler and quaternion round trips (all Shepperd branches),
chaining relative motions back to the original poses, pair targets, intrinsics scaling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.geometry import (
    chain,
    euler_zyx_to_matrix,
    invert,
    matrix_to_euler_zyx,
    matrix_to_quaternion,
    pair_targets,
    pose_to_target,
    quaternion_to_matrix,
    relative_pose,
    scale_intrinsics,
    target_to_pose,
    to_homogeneous,
    trajectory_from_targets,
)


def rz(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def ry(b: float) -> np.ndarray:
    return np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])


def rx(c: float) -> np.ndarray:
    return np.array([[1, 0, 0], [0, math.cos(c), -math.sin(c)], [0, math.sin(c), math.cos(c)]])


def random_angles(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    yaw, roll = rng.uniform(-math.pi, math.pi, (2, n))
    return np.stack([yaw, rng.uniform(-1.5, 1.5, n), roll], 1)


def random_poses(n: int, seed: int = 0) -> np.ndarray:
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = euler_zyx_to_matrix(random_angles(n, seed))
    poses[:, :3, 3] = np.random.default_rng(seed + 1).normal(0, 10, (n, 3))
    return poses


def test_hand_built_rotations():
    a, b, c = 0.3, -0.7, 1.1
    np.testing.assert_allclose(euler_zyx_to_matrix([a, 0, 0]), rz(a), atol=1e-15)
    np.testing.assert_allclose(euler_zyx_to_matrix([0, b, 0]), ry(b), atol=1e-15)
    np.testing.assert_allclose(euler_zyx_to_matrix([0, 0, c]), rx(c), atol=1e-15)
    np.testing.assert_allclose(euler_zyx_to_matrix([a, b, c]), rz(a) @ ry(b) @ rx(c), atol=1e-15)
    # camera axes: a yaw of +90 degrees about z (forward) maps x (right) onto y (down)
    np.testing.assert_allclose(euler_zyx_to_matrix([math.pi / 2, 0, 0]) @ [1, 0, 0], [0, 1, 0], atol=1e-15)


def test_euler_round_trip():
    angles = random_angles(500)
    rot = euler_zyx_to_matrix(angles)
    np.testing.assert_allclose(matrix_to_euler_zyx(rot), angles, atol=1e-12)
    np.testing.assert_allclose(rot @ np.swapaxes(rot, -1, -2), np.broadcast_to(np.eye(3), rot.shape), atol=1e-14)
    assert euler_zyx_to_matrix(angles.reshape(25, 20, 3)).shape == (25, 20, 3, 3)


def test_euler_gimbal_lock_keeps_the_matrix():
    for b in (math.pi / 2, -math.pi / 2):
        rot = euler_zyx_to_matrix([0.4, b, -0.2])
        back = matrix_to_euler_zyx(rot)
        assert back[1] == pytest.approx(b)
        np.testing.assert_allclose(euler_zyx_to_matrix(back), rot, atol=1e-7)


def test_quaternion_hand_values_and_all_branches():
    s = math.sqrt(0.5)
    np.testing.assert_allclose(matrix_to_quaternion(np.eye(3)), [1, 0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(matrix_to_quaternion(rz(math.pi / 2)), [s, 0, 0, s], atol=1e-15)
    np.testing.assert_allclose(matrix_to_quaternion(ry(-math.pi / 2)), [s, 0, -s, 0], atol=1e-15)
    # 180 degree turns: w = 0, the x, y and z branches of Shepperd's method
    for rot, quat in ((rx(math.pi), [0, 1, 0, 0]), (ry(math.pi), [0, 0, 1, 0]), (rz(math.pi), [0, 0, 0, 1])):
        np.testing.assert_allclose(np.abs(matrix_to_quaternion(rot)), quat, atol=1e-15)
    # near-180 turns about a tilted axis, so each branch wins with w > 0 small
    for axis in ([1, 0.2, 0.1], [0.1, 1, 0.2], [0.2, 0.1, 1]):
        axis = np.array(axis) / np.linalg.norm(axis)
        half = (math.pi - 0.1) / 2
        quat = np.array([math.cos(half), *(math.sin(half) * axis)])
        np.testing.assert_allclose(matrix_to_quaternion(quaternion_to_matrix(quat)), quat, atol=1e-13)


def test_quaternion_round_trip():
    rot = euler_zyx_to_matrix(random_angles(500, seed=3))
    quat = matrix_to_quaternion(rot)
    np.testing.assert_allclose(np.linalg.norm(quat, axis=-1), 1.0, atol=1e-14)
    assert (quat[:, 0] >= 0).all()
    np.testing.assert_allclose(quaternion_to_matrix(quat), rot, atol=1e-13)
    np.testing.assert_allclose(quaternion_to_matrix(-3 * quat), rot, atol=1e-13)  # normalised, sign-free


def test_targets_round_trip_both_parameterisations():
    motion = random_poses(50, seed=5)
    for rotation, size in (("euler", 6), ("quaternion", 7)):
        target = pose_to_target(motion, rotation)
        assert target.shape == (50, size)
        np.testing.assert_allclose(target[:, :3], motion[:, :3, 3])
        np.testing.assert_allclose(target_to_pose(target), motion, atol=1e-12)  # size picks the rotation
    with pytest.raises(ValueError, match="unknown rotation"):
        pose_to_target(motion, "axis-angle")
    with pytest.raises(ValueError, match="needs 6 values"):
        target_to_pose(np.zeros(7), "euler")


def test_invert_and_homogeneous():
    poses = random_poses(20)
    np.testing.assert_allclose(poses @ invert(poses), np.broadcast_to(np.eye(4), poses.shape), atol=1e-12)
    np.testing.assert_array_equal(to_homogeneous(poses[:, :3, :]), poses)
    with pytest.raises(ValueError, match="pose must be"):
        to_homogeneous(np.zeros((3, 3)))


def test_chain_of_relative_motions_gives_back_the_poses():
    poses = random_poses(30, seed=7)
    motions = relative_pose(poses[:-1], poses[1:])
    np.testing.assert_allclose(chain(motions, poses[0]), poses, atol=1e-9)
    # from identity: the trajectory relative to the first pose
    np.testing.assert_allclose(chain(motions[:, :3, :]), invert(poses[0]) @ poses, atol=1e-9)
    targets = pair_targets(poses, np.stack([np.arange(29), np.arange(1, 30)], 1))
    np.testing.assert_allclose(trajectory_from_targets(targets, poses[0]), poses, atol=1e-9)


def test_pair_targets_are_in_the_first_camera():
    # the first camera looks along world +x (turned 90 degrees about its y axis); the second is
    # 2 m further along its view direction and yawed by 0.1 rad about its own z
    first = np.eye(4)
    first[:3, :3] = ry(math.pi / 2)
    first[:3, 3] = [5, 1, -3]
    step = np.eye(4)
    step[:3, :3] = rz(0.1)
    step[:3, 3] = [0, 0, 2]
    second = first @ step
    np.testing.assert_allclose(second[:3, 3], [7, 1, -3], atol=1e-12)
    targets = pair_targets(np.stack([first, second, first]), np.array([[0, 1], [1, 0], [0, 2]]))
    np.testing.assert_allclose(targets[0], [0, 0, 2, 0.1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(target_to_pose(targets[1]), invert(step), atol=1e-12)
    np.testing.assert_allclose(targets[2], np.zeros(6), atol=1e-15)
    quat = pair_targets(np.stack([first, second]), np.array([[0, 1]]), "quaternion")[0]
    np.testing.assert_allclose(quat, [0, 0, 2, math.cos(0.05), 0, 0, math.sin(0.05)], atol=1e-12)


def test_scale_intrinsics_follows_pixel_centres():
    camera = np.array([[700.0, 0, 600, 70], [0, 710, 180, 0], [0, 0, 1, 0]])
    sx, sy = 300 / 1241, 94 / 376
    scaled = scale_intrinsics(camera, sx, sy)
    point = np.array([2.0, -1.0, 10.0, 1.0])
    u, v, w = camera @ point
    us, vs, ws = scaled @ point
    assert us / ws == pytest.approx((u / w + 0.5) * sx - 0.5)
    assert vs / ws == pytest.approx((v / w + 0.5) * sy - 0.5)
    np.testing.assert_array_equal(scale_intrinsics(camera, 1, 1), camera)


def test_mirror_target_is_the_motion_seen_in_a_mirrored_camera():
    """mirror_target(target(T)) == target(M T M), M = diag(-1, 1, 1), for random motions."""
    from pipeline.geometry import mirror_target

    rng = np.random.default_rng(4)
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0])
    for _ in range(20):
        motion = to_homogeneous(np.hstack([euler_zyx_to_matrix(rng.uniform(-0.5, 0.5, 3)), rng.normal(0, 1, (3, 1))]))
        assert np.allclose(mirror_target(pose_to_target(motion)), pose_to_target(mirror @ motion @ mirror))
