import numpy as np
import pytest

import g1_locomanip_env  # noqa: F401  (registers the env, sets MUJOCO_GL)
from controllers import G1WholeBodyModel
from g1_locomanip_env import G1LocoManipEnv


@pytest.fixture(scope="session")
def robot() -> G1WholeBodyModel:
    return G1WholeBodyModel()


@pytest.fixture(scope="session")
def env() -> G1LocoManipEnv:
    env = G1LocoManipEnv(action_mode="torque")
    yield env
    env.close()


def random_state(robot: G1WholeBodyModel, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A random (q, v) in Pinocchio convention: joints inside their limits, random base pose and twist."""
    q = robot.neutral()
    q[0:3] = rng.uniform(-1.0, 1.0, 3)
    quat = rng.normal(size=4)
    q[3:7] = quat / np.linalg.norm(quat)
    q[7:] = rng.uniform(robot.q_lower, robot.q_upper)
    v = rng.normal(size=robot.nv)
    return q, v
