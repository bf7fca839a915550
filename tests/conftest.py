"""Shared fixtures. The robot-model fixtures need neither MuJoCo nor Gymnasium (controller tests use only them); the
simulator fixture imports MuJoCo when a test asks for it.

Tests marked ``slow`` (long closed-loop rollouts) are deselected by default, so that ``pytest -q`` stays quick;
``pytest --run-slow`` runs everything (CI does).
"""

import os

import numpy as np
import pinocchio as pin
import pytest

from controllers.robot_description import FEET, STAND_POSE, contact_frame_names
from controllers.robot_model import G1WholeBodyModel

# Off-screen rendering needs its OpenGL backend chosen before MuJoCo is first imported (as the package does).
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
    os.environ["MUJOCO_GL"] = "egl"


def pytest_addoption(parser):
    parser.addoption("--run-slow", action="store_true", default=False, help="also run the tests marked slow")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--run-slow"):
        return
    slow = [item for item in items if "slow" in item.keywords]
    if slow:
        config.hook.pytest_deselected(items=slow)
        items[:] = [item for item in items if "slow" not in item.keywords]


@pytest.fixture(scope="session")
def ray_local():
    """A local Ray instance of 2 CPUs for the session's tests of the ``ray`` backend (skipped without Ray)."""
    ray = pytest.importorskip("ray")
    from g1_locomanip_env.parallel import connect_ray

    connect_ray(None, num_cpus=2)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="session")
def robot() -> G1WholeBodyModel:
    return G1WholeBodyModel()


@pytest.fixture(scope="session")
def sim():
    """One simulator for the tests that only read it or reset it first (import of MuJoCo deferred to here)."""
    from g1_locomanip_env.sim import G1Sim

    sim = G1Sim()
    yield sim
    sim.close()


def standing_state(robot: G1WholeBodyModel) -> tuple[np.ndarray, np.ndarray]:
    """The nominal standing configuration at rest, in Pinocchio alone: the joints of ``STAND_POSE``, the pelvis
    upright above the origin at the height that puts the lowest sole contact point on the floor (z = 0)."""
    q = robot.neutral()
    for name, angle in STAND_POSE.items():
        q[robot.model.joints[robot.model.getJointId(name)].idx_q] = angle
    model, data = robot.model, robot.model.createData()
    pin.framesForwardKinematics(model, data, q)
    lowest = min(data.oMf[model.getFrameId(n)].translation[2] for f in FEET for n in contact_frame_names(f))
    q[2] -= lowest
    return q, np.zeros(robot.nv)


def random_state(robot: G1WholeBodyModel, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A random (q, v) in Pinocchio convention: joints inside their limits, random base pose and twist."""
    q = robot.neutral()
    q[0:3] = rng.uniform(-1.0, 1.0, 3)
    quat = rng.normal(size=4)
    q[3:7] = quat / np.linalg.norm(quat)
    q[7:] = rng.uniform(robot.q_lower, robot.q_upper)
    v = rng.normal(size=robot.nv)
    return q, v
