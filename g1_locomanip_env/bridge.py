"""The one place that knows both MuJoCo's and Pinocchio's state conventions.

NOTE: the conventions that differ, for the free-flyer base:

=================  ======================================  =====================================
quantity           MuJoCo (``qpos``, ``qvel``, ``qfrc``)   Pinocchio (``q``, ``v``, forces)
=================  ======================================  =====================================
base position      world                                   world
base orientation   quaternion (w, x, y, z)                 quaternion (x, y, z, w)
base linear vel.   world axes                              base (pelvis) axes: ``R^T v_world``
base angular vel.  base axes                               base axes
base forces        force in world axes, torque in base     force in base axes, torque in base
joint order        MuJoCo's, mapped by joint name          ``ACTUATED_JOINTS``
=================  ======================================  =====================================

With ``v_pin = T v_mj`` (``T = diag(R^T, I, I)``), power is invariant, so generalised forces map with the
transpose: ``f_mj = T^T f_pin``.
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray

from controllers.robot_description import ACTUATED_JOINTS
from controllers.state import RobotState

__all__ = ["MujocoPinocchioBridge"]


class MujocoPinocchioBridge:
    """Maps MuJoCo ``(qpos, qvel)`` to Pinocchio ``(q, v)`` and back, and QP torques to ``ctrl``, by joint name."""

    def __init__(self, model: mujoco.MjModel, base_joint: str = "floating_base_joint") -> None:
        base = model.joint(base_joint)
        if base.type[0] != mujoco.mjtJoint.mjJNT_FREE:
            raise ValueError(f"{base_joint!r} is not a free joint")
        self.nq, self.nv, self.na = 7 + len(ACTUATED_JOINTS), 6 + len(ACTUATED_JOINTS), len(ACTUATED_JOINTS)
        self._base_q = int(base.qposadr[0])
        self._base_v = int(base.dofadr[0])
        self._joint_q = np.array([model.joint(n).qposadr[0] for n in ACTUATED_JOINTS])  # (na,)
        self._joint_v = np.array([model.joint(n).dofadr[0] for n in ACTUATED_JOINTS])  # (na,)
        self._actuator = np.array([model.actuator(n).id for n in ACTUATED_JOINTS])  # (na,)
        trn = model.actuator_trnid[self._actuator, 0]
        if not np.array_equal(trn, [model.joint(n).id for n in ACTUATED_JOINTS]):
            raise ValueError("each actuator must drive the joint of the same name")
        self.tau_limit = model.actuator_ctrlrange[self._actuator, 1].copy()  # (na,) N m
        self._tau_low = -self.tau_limit
        #: MuJoCo dof indices of the robot, in Pinocchio's v order.
        self.mj_dofs = np.concatenate([np.arange(self._base_v, self._base_v + 6), self._joint_v])
        self._R = np.zeros(9)
        b = self._base_q
        #: qpos entries of Pinocchio's q, in its order: position, quaternion (w, x, y, z) -> (x, y, z, w), joints
        self._q_from = np.concatenate([np.arange(b, b + 3), np.arange(b + 4, b + 7), [b + 3], self._joint_q])
        #: the actuators' ctrl entries as a slice when they are consecutive (the usual case), else the index array
        a = self._actuator
        self._ctrl = slice(int(a[0]), int(a[0]) + len(a)) if np.array_equal(a, np.arange(a[0], a[0] + len(a))) else a

    # ------------------------------------------------------------------ state
    def base_rotation(self, data: mujoco.MjData) -> NDArray[np.float64]:
        """World-from-pelvis rotation (3, 3) from the free joint's quaternion."""
        mujoco.mju_quat2Mat(self._R, data.qpos[self._base_q + 3 : self._base_q + 7])
        return self._R.reshape(3, 3).copy()

    def state(self, data: mujoco.MjData) -> RobotState:
        """Pinocchio ``(q, v)`` of the robot in ``data``."""
        q = data.qpos[self._q_from]  # NOTE: the quaternion (w, x, y, z) -> (x, y, z, w)
        v = data.qvel[self.mj_dofs]
        b = self._base_q
        mujoco.mju_quat2Mat(self._R, data.qpos[b + 3 : b + 7])
        v[0:3] = self._R.reshape(3, 3).T @ v[0:3]  # NOTE: world -> base axes
        return RobotState(q=q, v=v, time_s=float(data.time))

    def set_state(self, data: mujoco.MjData, q: NDArray[np.float64], v: NDArray[np.float64]) -> None:
        """Write Pinocchio ``(q, v)`` into ``data.qpos`` / ``data.qvel`` (the robot's entries only)."""
        q, v = np.asarray(q, dtype=float), np.asarray(v, dtype=float)
        if q.shape != (self.nq,) or v.shape != (self.nv,):
            raise ValueError(f"expected q ({self.nq},) and v ({self.nv},), got {q.shape} and {v.shape}")
        b, bv = self._base_q, self._base_v
        data.qpos[b : b + 3] = q[0:3]
        data.qpos[b + 3] = q[6]
        data.qpos[b + 4 : b + 7] = q[3:6]
        data.qpos[self._joint_q] = q[7:]
        data.qvel[bv : bv + 3] = self.base_rotation(data) @ v[0:3]
        data.qvel[bv + 3 : bv + 6] = v[3:6]
        data.qvel[self._joint_v] = v[6:]

    def generalized_force_to_mujoco(self, data: mujoco.MjData, f_pin: NDArray[np.float64]) -> NDArray[np.float64]:
        """A Pinocchio generalised force (nv,) as MuJoCo's, in the robot's dofs of ``data.qvel`` (nv,)."""
        f_mj = np.array(f_pin, dtype=float)
        f_mj[0:3] = self.base_rotation(data) @ f_mj[0:3]
        return f_mj

    def generalized_force_to_pinocchio(self, data: mujoco.MjData, f_mj: NDArray[np.float64]) -> NDArray[np.float64]:
        """A MuJoCo generalised force on the robot's dofs (nv,), e.g. ``qfrc_bias[mj_dofs]``, as Pinocchio's."""
        f_pin = np.array(f_mj, dtype=float)
        f_pin[0:3] = self.base_rotation(data).T @ f_pin[0:3]
        return f_pin

    # ------------------------------------------------------------------ torques
    def write_torques(self, data: mujoco.MjData, tau: NDArray[np.float64]) -> None:
        """Write joint torques (na,) in ``ACTUATED_JOINTS`` order to ``data.ctrl``.

        Raises ``ValueError`` on a wrong shape or a non-finite value (nothing is written); values beyond the
        actuator limits are clipped to them, as MuJoCo would.
        """
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (self.na,):
            raise ValueError(f"tau must have shape ({self.na},), got {tau.shape}")
        if not np.isfinite(tau).all():
            raise ValueError("tau has non-finite entries; nothing was written to ctrl")
        ctrl = data.ctrl[self._ctrl]  # a view when the actuators are consecutive
        np.minimum(tau, self.tau_limit, out=ctrl)
        np.maximum(ctrl, self._tau_low, out=ctrl)
        if not isinstance(self._ctrl, slice):
            data.ctrl[self._ctrl] = ctrl

    def read_torques(self, data: mujoco.MjData) -> NDArray[np.float64]:
        """The joint torques (na,) currently in ``data.ctrl``."""
        return data.ctrl[self._actuator].copy()
