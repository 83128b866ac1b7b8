"""The xArm7 model: URDF in sync with the DH table, FK against an independent numpy DH."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from lapp_sim.kinematics import check_joints, flange_pose
from lapp_sim.urdf import URDF_PATH, xarm7_urdf_text
from lapp_sim.world import World
from lapp_sim.xarm7 import HOME, JOINT_LOWER, JOINT_NAMES, JOINT_UPPER
from tests.support.scenes import make_scene


def test_committed_urdf_matches_generator():
    assert URDF_PATH.read_text() == xarm7_urdf_text(), "run `python -m lapp_sim.urdf` to regenerate the URDF"


def test_urdf_joint_names_limits_and_flange_link():
    client = pb.connect(pb.DIRECT)
    try:
        robot = pb.loadURDF(str(URDF_PATH), useFixedBase=True, physicsClientId=client)
        infos = [pb.getJointInfo(robot, j, physicsClientId=client) for j in range(pb.getNumJoints(robot, physicsClientId=client))]
        revolute = [i for i in infos if i[2] == pb.JOINT_REVOLUTE]
        assert [i[1].decode() for i in revolute] == list(JOINT_NAMES)
        assert infos[6][12].decode() == "link7"
        np.testing.assert_allclose([i[8] for i in revolute], JOINT_LOWER)
        np.testing.assert_allclose([i[9] for i in revolute], JOINT_UPPER)
        assert np.degrees(JOINT_UPPER[1]) == pytest.approx(120) and np.degrees(JOINT_LOWER[3]) == pytest.approx(-11)
    finally:
        pb.disconnect(client)


def test_pybullet_fk_matches_numpy_dh_within_1mm():
    from tests.support.scenes import random_configs

    q = random_configs(1000, seed=1)
    expected = flange_pose(q)
    client = pb.connect(pb.DIRECT)
    try:
        robot = pb.loadURDF(str(URDF_PATH), useFixedBase=True, physicsClientId=client)
        pos_err, rot_err = [], []
        for k in range(len(q)):
            pb.resetJointStatesMultiDof(robot, list(range(7)), [[v] for v in q[k]], physicsClientId=client)
            state = pb.getLinkState(robot, 6, computeForwardKinematics=True, physicsClientId=client)
            pos_err.append(np.linalg.norm(np.asarray(state[4]) - expected[k, :3, 3]))
            rot = np.asarray(pb.getMatrixFromQuaternion(state[5])).reshape(3, 3)
            rot_err.append(np.abs(rot - expected[k, :3, :3]).max())
    finally:
        pb.disconnect(client)
    assert max(pos_err) < 1e-3
    assert max(rot_err) < 1e-6


def test_dh_zero_pose_is_ufactory_convention():
    # UFACTORY's zero: shoulder at 267 mm, elbow at 267 + 293 mm, flange pointing down.
    t = flange_pose(np.zeros(7))[0]
    np.testing.assert_allclose(t[:3, 2], [0, 0, -1], atol=1e-9)
    np.testing.assert_allclose(t[:3, 3], [0.0525 + 0.0775 + 0.076, 0.0, 0.267 + 0.293 - 0.3425 - 0.097], atol=1e-9)


def test_home_is_raised_clear_of_the_table():
    t = flange_pose(HOME)[0]
    assert t[2, 3] > 0.2  # flange 25 cm above the table, tool below it still clear
    with World(make_scene()) as world:
        labels = world.query(HOME)
    assert not labels.table_collision[0] and labels.table_distance[0] > 0.05


@pytest.mark.parametrize("q", [np.zeros(7), HOME], ids=["zero", "home"])
def test_no_self_collision_at_zero_and_home(q):
    with World(make_scene()) as world:
        assert not world.self_collision(q)[0]


def test_self_collision_check_can_fire():
    from tests.support.scenes import random_configs

    with World(make_scene()) as world:
        hits = world.self_collision(random_configs(300, seed=3))
    assert 0.02 < hits.mean() < 0.9  # folded arms hit themselves, most random poses do not


@pytest.mark.parametrize("bad, field", [(np.zeros(6), "shape"), (np.array([0, 0, np.nan, 0, 0, 0, 0]), "joint3")])
def test_bad_joint_input_names_the_problem(bad, field):
    with pytest.raises(ValueError, match=field):
        check_joints(bad)
