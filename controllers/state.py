"""The robot state as the controller sees it, in Pinocchio's convention (see ``controllers.robot_model``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["RobotState"]


@dataclass(frozen=True, slots=True)
class RobotState:
    """``q`` (nq,) with the base quaternion (x, y, z, w); ``v`` (nv,) with the base twist in the base frame."""

    q: NDArray[np.float64]
    v: NDArray[np.float64]
    time_s: float = 0.0
