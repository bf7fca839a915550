"""Pinocchio model of the G1 23-DOF with a free-flyer: the one owner of Pinocchio's Model and Data.

Conventions (Pinocchio's, used everywhere in ``controllers``):

* ``q`` (nq = 30): base position in the world, base quaternion **(x, y, z, w)**, then the 23 joint angles in
  :data:`~controllers.robot_description.ACTUATED_JOINTS` order.
* ``v`` (nv = 29): base linear and angular velocity **both in the base (pelvis) frame**, then joint rates.
* Jacobians and drifts are in ``LOCAL_WORLD_ALIGNED``: the twist of a frame's origin expressed in world axes,
  ``[p_dot_w; omega_w] = J(q) v``, and the drift is the classical acceleration at zero joint acceleration,
  ``J_dot v = d/dt(J v) - J qdd``, so that ``[p_ddot_w; omega_dot_w] = J qdd + J_dot v``.

:meth:`G1WholeBodyModel.update` runs the Pinocchio algorithms once per control tick (CRBA, RNEA, joint
Jacobians, CoM and its Jacobian, second-order kinematics for the drifts); everything else only reads the
result. The per-call methods (``mass_matrix(q)``, ``nle(q, v)``, ...) call ``update`` only when asked about a
state other than the current one.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from controllers.robot_description import (
    ACTUATED_JOINTS,
    FEET,
    LOCKED_JOINTS,
    contact_frame_names,
    foot_contact_points,
    g1_urdf_path,
    sole_frame_name,
    sole_offset,
)

__all__ = ["PAYLOAD_FRAME", "PAYLOAD_HAND", "G1WholeBodyModel"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
#: The hand that grasps, and an operational frame on it at the held payload's CoM (at the hand without one).
PAYLOAD_HAND = "left_rubber_hand"
PAYLOAD_FRAME = "left_payload"


class G1WholeBodyModel:
    """Rigid-body model of the G1 23-DOF (free-flyer) for the whole-body controller.

    Args:
        armature: rotor inertia (kg m^2) added to the diagonal of the mass matrix per joint name; it must match
            the armature the simulator uses, or the two mass matrices differ.
    """

    def __init__(self, *, armature: Mapping[str, float] | None = None) -> None:
        full = pin.buildModelFromUrdf(str(g1_urdf_path()), pin.JointModelFreeFlyer())
        lock_ids = [full.getJointId(name) for name in LOCKED_JOINTS]
        model = pin.buildReducedModel(full, lock_ids, pin.neutral(full))
        joint_names = tuple(model.names[2:])  # skip "universe" and the free flyer
        if joint_names != ACTUATED_JOINTS:
            raise RuntimeError(f"unexpected joint order in the G1 description: {joint_names}")
        self._add_foot_frames(model)
        self._add_payload_frame(model)
        if armature:
            for name, value in armature.items():
                if name not in ACTUATED_JOINTS:
                    raise ValueError(f"armature: unknown joint {name!r}; valid joints: {list(ACTUATED_JOINTS)}")
                if not np.isfinite(value) or value < 0:
                    raise ValueError(f"armature[{name!r}] must be finite and >= 0, got {value}")
                model.armature[model.joints[model.getJointId(name)].idx_v] = float(value)
        self.model: pin.Model = model
        self.data: pin.Data = model.createData()

        self.nq: int = model.nq
        self.nv: int = model.nv
        self.na: int = model.nv - 6
        #: Selection matrix (na, nv): S v picks the actuated joint rates; S^T tau maps torques to forces.
        self.S: NDArray[np.float64] = np.hstack([np.zeros((self.na, 6)), np.eye(self.na)])
        self.total_mass: float = float(sum(inertia.mass for inertia in model.inertias))
        self.tau_max: NDArray[np.float64] = model.effortLimit[6:].copy()  # (na,) N m
        self.q_lower: NDArray[np.float64] = model.lowerPositionLimit[7:].copy()  # (na,) rad
        self.q_upper: NDArray[np.float64] = model.upperPositionLimit[7:].copy()  # (na,) rad
        self.qd_max: NDArray[np.float64] = model.velocityLimit[6:].copy()  # (na,) rad/s
        self.gravity: NDArray[np.float64] = model.gravity.linear.copy()
        self.frame_names: tuple[str, ...] = tuple(f.name for f in model.frames)
        self._frame_ids = {name: i for i, name in enumerate(self.frame_names)}

        self._q = np.full(self.nq, np.nan)
        self._v = np.full(self.nv, np.nan)
        self._q_view, self._v_view = self._q.view(), self._v.view()
        self._q_view.flags.writeable = self._v_view.flags.writeable = False
        self._a0 = np.zeros(self.nv)
        # CRBA fills M's upper triangle: the lower one is copied from it, as flat indices into M's memory (either
        # order), one gather per update instead of a masked copy of the whole matrix
        order = "F" if self.data.M.flags.f_contiguous else "C"
        at = np.arange(self.nv * self.nv).reshape(self.nv, self.nv, order=order)
        lower = np.tri(self.nv, k=-1, dtype=bool)
        self._M_lower, self._M_upper = at[lower], at.T[lower]
        self._centroidal_revision = -1  # the revision Ag, dAg were computed at (centroidal_map)
        self._robot_mass = self.total_mass
        self._payload: tuple[int, pin.Inertia] | None = None  # (joint id, the joint's own inertia before)
        #: Pinocchio passes run so far (calls of :meth:`update`): what a tick costs in rigid-body analysis.
        self.update_count = 0
        #: Changes whenever what :attr:`data` describes changes (an update, a payload attached or detached): a
        #: reader that updated the model at a state knows it still holds that state while this is unchanged.
        self.revision = 0
        self._jacobians: dict[int, NDArray[np.float64]] = {}  # frame id -> LWA Jacobian of this revision

    @staticmethod
    def _add_foot_frames(model: pin.Model) -> None:
        for foot in FEET:
            parent = model.getFrameId(foot)
            frame = model.frames[parent]
            points = {sole_frame_name(foot): sole_offset(foot)}
            points.update(zip(contact_frame_names(foot), foot_contact_points(foot), strict=True))
            for name, offset in points.items():
                placement = frame.placement * pin.SE3(np.eye(3), np.asarray(offset, dtype=float))
                model.addFrame(pin.Frame(name, frame.parentJoint, parent, placement, pin.FrameType.OP_FRAME))

    @staticmethod
    def _add_payload_frame(model: pin.Model) -> None:
        """``PAYLOAD_FRAME`` on the grasping hand: at the hand until a payload is attached, then at its CoM."""
        parent = model.getFrameId(PAYLOAD_HAND)
        frame = model.frames[parent]
        model.addFrame(pin.Frame(PAYLOAD_FRAME, frame.parentJoint, parent, frame.placement, pin.FrameType.OP_FRAME))

    # ------------------------------------------------------------------ state
    def neutral(self) -> NDArray[np.float64]:
        """Neutral configuration: base at the origin, identity orientation, all joints at zero."""
        return pin.neutral(self.model)

    def update(self, q: NDArray[np.float64], v: NDArray[np.float64]) -> None:
        """Run the per-tick Pinocchio pass at ``(q, v)``; every getter below reads its result."""
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        if q.shape != (self.nq,) or v.shape != (self.nv,):
            raise ValueError(f"expected q of shape ({self.nq},) and v of shape ({self.nv},), got {q.shape}, {v.shape}")
        m, d = self.model, self.data
        pin.computeAllTerms(m, d, q, v)  # M (upper triangle), nle, joint Jacobians, com, Jcom, energies
        pin.centerOfMass(m, d, q, v, self._a0)  # second-order kinematics at qdd = 0: drifts in d.a, d.acom
        pin.updateFramePlacements(m, d)
        M = d.M.ravel(order="K")  # a view of M's memory
        M[self._M_lower] = M[self._M_upper]  # CRBA fills the upper triangle only
        self._q[:] = q
        self._v[:] = v
        self.update_count += 1
        self.revision += 1
        self._jacobians.clear()

    @property
    def q(self) -> NDArray[np.float64]:
        """Configuration of the last :meth:`update` (read-only view; pass it back to skip the state check)."""
        return self._q_view

    @property
    def v(self) -> NDArray[np.float64]:
        """Velocity of the last :meth:`update` (read-only view)."""
        return self._v_view

    # ------------------------------------------------------------------ current-state readers (per tick)
    # After update(), tasks read the result through these, by frame id, without state checks or copies.
    def placement(self, fid: int) -> pin.SE3:
        """World pose of frame ``fid`` at the current state (Pinocchio's own object: read, do not modify)."""
        return self.data.oMf[fid]

    def jacobian_lwa(self, fid: int) -> NDArray[np.float64]:
        """LOCAL_WORLD_ALIGNED Jacobian (6, nv) of frame ``fid`` at the current state: computed once per state
        (the foot tasks and the contacts share the soles'), read-only."""
        J = self._jacobians.get(fid)
        if J is None:
            J = self._jacobians[fid] = pin.getFrameJacobian(self.model, self.data, fid, _LWA)
            J.flags.writeable = False
        return J

    def drift_lwa(self, fid: int) -> NDArray[np.float64]:
        """Drift J_dot v (6,) of frame ``fid`` at the current state (classical acceleration at qdd = 0)."""
        # NOTE: copy: .vector is a view into the temporary Motion pinocchio returns.
        return np.array(pin.getFrameClassicalAcceleration(self.model, self.data, fid, _LWA).vector)

    def _ensure(self, q: NDArray[np.float64], v: NDArray[np.float64] | None = None) -> None:
        same_q = (q.base is self._q) or np.array_equal(q, self._q)
        if same_q and (v is None or (v.base is self._v) or np.array_equal(v, self._v)):
            return
        self.update(q, self._a0 if v is None else v)

    def frame_id(self, name: str) -> int:
        """Index of a Pinocchio frame; unknown names raise ``ValueError`` listing the valid ones."""
        try:
            return self._frame_ids[name]
        except KeyError:
            raise ValueError(f"unknown frame {name!r}; valid frames: {sorted(self.frame_names)}") from None

    # ------------------------------------------------------------------ dynamics
    def mass_matrix(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """Joint-space inertia M(q) (nv, nv) by CRBA, armature included."""
        self._ensure(q)
        return self.data.M.copy()

    def nle(self, q: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
        """Nonlinear effects h(q, v) = C(q, v) v + g(q) (nv,) by RNEA."""
        self._ensure(q, v)
        return self.data.nle.copy()

    def kinetic_energy(self, q: NDArray[np.float64], v: NDArray[np.float64]) -> float:
        """Kinetic energy 1/2 v^T M v (J)."""
        self._ensure(q, v)
        return float(0.5 * v @ self.data.M @ v)

    # ------------------------------------------------------------------ kinematics
    def fk_frame(self, q: NDArray[np.float64], name: str) -> pin.SE3:
        """World pose of frame ``name``."""
        fid = self.frame_id(name)
        self._ensure(q)
        return pin.SE3(self.placement(fid))

    def jacobian_frame(self, q: NDArray[np.float64], name: str) -> NDArray[np.float64]:
        """Frame Jacobian (6, nv) in LOCAL_WORLD_ALIGNED: rows [linear; angular] in world axes."""
        fid = self.frame_id(name)
        self._ensure(q)
        return self.jacobian_lwa(fid).copy()

    def frame_drift(self, q: NDArray[np.float64], v: NDArray[np.float64], name: str) -> NDArray[np.float64]:
        """Drift J_dot v (6,) of :meth:`jacobian_frame`: the frame's classical acceleration at qdd = 0."""
        fid = self.frame_id(name)
        self._ensure(q, v)
        return self.drift_lwa(fid)


    def com(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """Centre of mass in the world (3,)."""
        self._ensure(q)
        return self.data.com[0].copy()

    def com_velocity(self, q: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
        """CoM velocity in the world (3,)."""
        self._ensure(q, v)
        return self.data.vcom[0].copy()

    def jacobian_com(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        """CoM Jacobian (3, nv) in world axes."""
        self._ensure(q)
        return self.data.Jcom.copy()

    def com_drift(self, q: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
        """Drift J_com_dot v (3,): CoM acceleration at qdd = 0."""
        self._ensure(q, v)
        return self.data.acom[0].copy()


    def centroidal_drift(self, q: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
        """``A_G_dot v`` (6,): the rate of the centroidal momentum at qdd = 0."""
        self._ensure(q, v)
        return self.centroidal_map()[1] @ v

    def centroidal_map(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(A_G, A_G_dot)`` (6, nv) at the current state: the centroidal momentum is ``A_G v``. Computed on first
        use per state (only the angular-momentum task needs it), read-only."""
        d = self.data
        if self._centroidal_revision != self.revision:
            pin.computeCentroidalMapTimeVariation(self.model, d, self._q, self._v)
            pin.centerOfMass(self.model, d, self._q, self._v, self._a0)  # (restores the drifts in d.a)
            pin.updateFramePlacements(self.model, d)
            self._centroidal_revision = self.revision
        return d.Ag, d.dAg

    # ------------------------------------------------------------------ payload
    @property
    def payload_mass(self) -> float:
        """Mass (kg) of the attached payload, 0 without one."""
        return self.total_mass - self._robot_mass

    def attach_payload(
        self, mass: float, com_offset: NDArray[np.float64], inertia: NDArray[np.float64] | None = None
    ) -> None:
        """Make a body grasped by ``PAYLOAD_HAND`` part of the link that holds it: its mass ``mass`` (kg), CoM at
        ``com_offset`` (m, in the hand frame's axes) and rotational inertia ``inertia`` (3, 3) about its CoM (hand
        axes; default a point mass) are added to the inertia of the hand's parent joint, and ``PAYLOAD_FRAME``
        moves to the payload's CoM. Every dynamic quantity (M, h, CoM, centroidal
        momentum) then includes it, so the QP plans with the load. One payload at a time; the state must be
        updated again (``update``) before the next read."""
        if self._payload is not None:
            raise ValueError("a payload is already attached; detach_payload() first")
        if not (np.isfinite(mass) and mass > 0):
            raise ValueError(f"payload mass must be finite and > 0 kg, got {mass}")
        offset = np.asarray(com_offset, dtype=float)
        I = np.zeros((3, 3)) if inertia is None else np.asarray(inertia, dtype=float)
        if offset.shape != (3,) or I.shape != (3, 3) or not (np.isfinite(offset).all() and np.isfinite(I).all()):
            raise ValueError(f"com_offset must be (3,) and inertia (3, 3), finite; got {offset.shape}, {I.shape}")
        f = self.model.frames[self.frame_id(PAYLOAD_HAND)]
        joint = f.parentJoint
        load = f.placement.act(pin.Inertia(float(mass), offset, I))  # in the joint frame
        self._payload = (joint, pin.Inertia(self.model.inertias[joint]))
        self.model.inertias[joint] = self.model.inertias[joint] + load
        pf = self.model.frames[self.frame_id(PAYLOAD_FRAME)]
        pf.placement = f.placement * pin.SE3(np.eye(3), offset)
        self.model.frames[self.frame_id(PAYLOAD_FRAME)] = pf
        self.total_mass = self._robot_mass + float(mass)
        self._q[:] = np.nan  # cached state is stale
        self.revision += 1
        self._jacobians.clear()

    def detach_payload(self) -> None:
        """Undo :meth:`attach_payload` (no-op without a payload)."""
        if self._payload is None:
            return
        joint, original = self._payload
        self.model.inertias[joint] = original
        pf = self.model.frames[self.frame_id(PAYLOAD_FRAME)]
        pf.placement = self.model.frames[self.frame_id(PAYLOAD_HAND)].placement
        self.model.frames[self.frame_id(PAYLOAD_FRAME)] = pf
        self._payload = None
        self.total_mass = self._robot_mass
        self._q[:] = np.nan
        self.revision += 1
        self._jacobians.clear()

    def compute_com_with_load(
        self, q: NDArray[np.float64], mass: float, frame: str, offset: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """CoM (3,) of the robot plus a point mass ``mass`` (kg) held at ``offset`` (m, in ``frame``'s axes): where
        the CoM task's target goes when a load of that mass is grasped there (equal to :meth:`com` after
        :meth:`attach_payload` with the same load)."""
        if not np.isfinite(mass) or mass < 0:
            raise ValueError(f"mass must be finite and >= 0 kg, got {mass}")
        offset = np.asarray(offset, dtype=float)
        if offset.shape != (3,):
            raise ValueError(f"offset must have shape (3,), got {offset.shape}")
        load_pos_w = self.fk_frame(q, frame).act(offset)
        return (self.total_mass * self.com(q) + mass * load_pos_w) / (self.total_mass + mass)
