"""Whole-body inverse kinematics for planning: a configuration consistent with hand and CoM targets.

Planners use it to give the QP references that agree with each other (posture, CoM, pelvis and hand), so that
the weighted tasks do not fight at steady state. Damped Gauss-Newton on the tangent space of the free-flyer
configuration, with the feet held where they are:

    dq = argmin  sum_i w_i |J_i dq - e_i|^2 + lambda |dq|^2,     q <- integrate(q, dq),  joints clamped to limits

It runs on its own ``pin.Data``, so it never disturbs the controller's per-tick model state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import NDArray

from controllers.robot_description import FEET, sole_frame_name
from controllers.robot_model import G1WholeBodyModel

__all__ = ["IKResult", "IKWeights", "whole_body_ik"]

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


@dataclass(frozen=True, kw_only=True)
class IKWeights:
    feet: float = 1e4
    com_xy: float = 1e3
    com_z: float = 0.0  # CoM height free unless a target height is weighted
    hands: float = 1e3
    pelvis_orientation: float = 1.0
    posture: float = 0.01
    damping: float = 1e-4


@dataclass(frozen=True)
class IKResult:
    q: NDArray[np.float64]
    com: NDArray[np.float64]
    hand_errors_m: dict[str, float]
    iterations: int


def whole_body_ik(
    robot: G1WholeBodyModel,
    q0: NDArray[np.float64],
    hand_targets: dict[str, NDArray[np.float64]],
    *,
    hand_rotations: dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]] | None = None,
    com_target: NDArray[np.float64] | None = None,
    posture: NDArray[np.float64] | None = None,
    weights: IKWeights | None = None,
    iterations: int = 300,
    tol: float = 1e-6,
    max_step: float = 0.05,
) -> IKResult:
    """Configuration near ``q0`` putting each hand frame of ``hand_targets`` at its world position, the feet where
    they are in ``q0``, the CoM at ``com_target`` (default: its ``q0`` position; xy and z weighted separately), the
    pelvis upright and the joints near ``posture`` (default: ``q0``'s). ``hand_rotations``: ``{frame: (R, w)}``, the
    frame's rotation error ``log3(R R_frame^T)`` (world axes) weighted per axis by ``w`` (3,), e.g. ``(w, w, 0)``
    to ask for a tilt and leave the heading free."""
    w = weights or IKWeights()
    rotations = {}
    for frame, (R, axis_w) in (hand_rotations or {}).items():
        R, axis_w = np.asarray(R, dtype=float), np.asarray(axis_w, dtype=float)
        if R.shape != (3, 3) or axis_w.shape != (3,) or not (np.isfinite(axis_w).all() and (axis_w >= 0).all()):
            raise ValueError(f"hand_rotations[{frame!r}] must be (3x3 rotation, 3 finite weights >= 0)")
        rotations[robot.frame_id(frame)] = (R, np.sqrt(axis_w))
    model = robot.model
    data = model.createData()
    for frame in hand_targets:
        robot.frame_id(frame)
    pin.framesForwardKinematics(model, data, q0)
    feet = {f: pin.SE3(data.oMf[robot.frame_id(sole_frame_name(f))]) for f in FEET}
    com_ref = pin.centerOfMass(model, data, q0) if com_target is None else np.asarray(com_target, dtype=float)
    posture_ref = q0[7:].copy() if posture is None else np.asarray(posture, dtype=float)
    pelvis_R = pin.rpy.rpyToMatrix(0.0, 0.0, pin.rpy.matrixToRpy(data.oMf[robot.frame_id("pelvis")].rotation)[2])
    q = q0.copy()
    sqrt_com = np.sqrt([w.com_xy, w.com_xy, w.com_z])
    it = 0
    for it in range(1, iterations + 1):  # noqa: B007
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        rows, errs = [], []
        for foot, T_ref in feet.items():
            fid = robot.frame_id(sole_frame_name(foot))
            T = data.oMf[fid]
            e = np.concatenate([T_ref.translation - T.translation, pin.log3(T_ref.rotation @ T.rotation.T)])
            rows.append(np.sqrt(w.feet) * pin.getFrameJacobian(model, data, fid, _LWA))
            errs.append(np.sqrt(w.feet) * e)
        Jcom = pin.jacobianCenterOfMass(model, data, q)
        rows.append(sqrt_com[:, None] * Jcom)
        errs.append(sqrt_com * (com_ref - data.com[0]))
        for frame, target in hand_targets.items():
            fid = robot.frame_id(frame)
            rows.append(np.sqrt(w.hands) * pin.getFrameJacobian(model, data, fid, _LWA)[:3])
            errs.append(np.sqrt(w.hands) * (np.asarray(target) - data.oMf[fid].translation))
        for fid, (R, sqrt_w) in rotations.items():
            rows.append(sqrt_w[:, None] * pin.getFrameJacobian(model, data, fid, _LWA)[3:])
            errs.append(sqrt_w * pin.log3(R @ data.oMf[fid].rotation.T))
        pid = robot.frame_id("pelvis")
        rows.append(np.sqrt(w.pelvis_orientation) * pin.getFrameJacobian(model, data, pid, _LWA)[3:])
        errs.append(np.sqrt(w.pelvis_orientation) * pin.log3(pelvis_R @ data.oMf[pid].rotation.T))
        rows.append(np.sqrt(w.posture) * robot.S)
        errs.append(np.sqrt(w.posture) * (posture_ref - q[7:]))
        J, e = np.vstack(rows), np.concatenate(errs)
        dq = np.linalg.solve(J.T @ J + w.damping * np.eye(model.nv), J.T @ e)
        dq *= min(1.0, max_step / max(np.abs(dq).max(), 1e-12))  # trust region: linearisation holds
        q = pin.integrate(model, q, dq)
        q[7:] = np.clip(q[7:], robot.q_lower, robot.q_upper)
        if np.abs(dq).max() < tol:
            break
    pin.framesForwardKinematics(model, data, q)
    errors = {
        f: float(np.linalg.norm(np.asarray(t) - data.oMf[robot.frame_id(f)].translation))
        for f, t in hand_targets.items()
    }
    return IKResult(q=q, com=pin.centerOfMass(model, data, q).copy(), hand_errors_m=errors, iterations=it)
