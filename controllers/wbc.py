"""The whole-body controller: the task set, the stance, and one QP solve per control tick.

Tick: ``RobotState -> G1WholeBodyModel.update (one Pinocchio pass) -> task terms -> WholeBodyQP -> WbcSolution``.
Planners (gait, state machine, scenario scripts) set task references and the stance between ticks; nothing here
reads back from the solver into the tasks.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from controllers.contacts import ContactConfig, FootContacts
from controllers.qp import QPConfig, WbcSolution, WholeBodyQP
from controllers.robot_description import ACTUATED_JOINTS, FEET, HANDS, sole_frame_name
from controllers.robot_model import G1WholeBodyModel
from controllers.state import RobotState
from controllers.tasks import AngularMomentumTask, CoMTask, FrameTask, OrientationTask, PostureTask, Task
from controllers.timing import TASKS, StageTimer

__all__ = ["TaskGains", "WbcConfig", "WholeBodyController"]


@dataclass(frozen=True, kw_only=True)
class TaskGains:
    """PD gains and weight of one task (``kd=None``: 2 sqrt(kp))."""

    kp: float
    weight: float
    kd: float | None = None

    def __post_init__(self) -> None:
        for name in ("kp", "weight"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"TaskGains.{name} must be finite and >= 0, got {value}")
        if self.kd is not None and not (math.isfinite(self.kd) and self.kd >= 0):
            raise ValueError(f"TaskGains.kd must be None or finite and >= 0, got {self.kd}")


@dataclass(frozen=True, kw_only=True)
class WbcConfig:
    """Task gains and weights (seed document: CoM 1000, feet 100, hands 10, posture 1), contacts, QP, rate."""

    com: TaskGains = TaskGains(kp=100.0, weight=1000.0)
    #: The feet's gains; ``weight`` is a swinging (not loaded) foot's.
    feet: TaskGains = TaskGains(kp=100.0, weight=100.0)
    #: The weight of a foot in contact. Its acceleration is the contact's, so its task outweighs the CoM's: with the
    #: swing weight (100) the QP bought CoM acceleration by moving a nearly unloaded stance foot (a 100 N x 0.1 s push
    #: backward-left rolled the right foot 9.6 deg and moved it 1.5 cm). 500: within 0.74 cm from every direction
    #: (300 still stepped; 1000 held the feet within 0.5 cm but slowed a backward push's recovery past 2 s).
    stance_foot_weight: float = 500.0
    hands: TaskGains = TaskGains(kp=100.0, weight=10.0)
    #: Weight of the hands' orientation rows relative to ``hands.weight`` (0: position-only hands).
    hand_orientation_scale: float = 0.0
    pelvis: TaskGains = TaskGains(kp=100.0, weight=10.0)
    posture: TaskGains = TaskGains(kp=10.0, weight=1.0)
    #: Centroidal angular momentum damping (kp unused); weight 0 leaves the task out.
    angular_momentum: TaskGains = TaskGains(kp=0.0, kd=10.0, weight=0.0)
    #: While a hand task is active, the posture stiffness (kp) of that arm's joints is scaled by this (damping is
    #: kept): the hand owns the arm and posture only damps its null space, instead of biasing the hand's steady
    #: state towards the nominal arm pose.
    reach_posture_scale: float = 0.0
    contacts: ContactConfig = field(default_factory=ContactConfig)
    qp: QPConfig = field(default_factory=QPConfig)
    dt: float = 0.002

    def __post_init__(self) -> None:
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"WbcConfig.dt must be finite and > 0, got {self.dt}")
        if not (math.isfinite(self.stance_foot_weight) and self.stance_foot_weight >= 0):
            raise ValueError(f"WbcConfig.stance_foot_weight must be finite and >= 0, got {self.stance_foot_weight}")
        if not (math.isfinite(self.reach_posture_scale) and 0 <= self.reach_posture_scale <= 1):
            raise ValueError(f"WbcConfig.reach_posture_scale must be in [0, 1], got {self.reach_posture_scale}")
        if not (math.isfinite(self.hand_orientation_scale) and self.hand_orientation_scale >= 0):
            raise ValueError(
                f"WbcConfig.hand_orientation_scale must be finite and >= 0, got {self.hand_orientation_scale}"
            )


class WholeBodyController:
    """Tasks ``com``, ``left_foot``/``right_foot`` (soles), ``left_hand``/``right_hand`` (off until enabled),
    ``pelvis`` (orientation) and ``posture``, over the QP of :mod:`controllers.qp`."""

    def __init__(self, robot: G1WholeBodyModel, config: WbcConfig | None = None) -> None:
        self.robot = robot
        self.config = cfg = config or WbcConfig()
        self.contacts = FootContacts(cfg.contacts)
        self.qp = WholeBodyQP(robot, self.contacts, cfg.qp)
        self.timer: StageTimer | None = None  # see attach_timer
        self.com = CoMTask(kp=cfg.com.kp, kd=cfg.com.kd, weight=cfg.com.weight)
        self.feet = {
            foot: FrameTask(
                sole_frame_name(foot),
                kp=cfg.feet.kp,
                kd=cfg.feet.kd,
                weight=cfg.feet.weight,
                name=f"{foot.split('_')[0]}_foot",
            )
            for foot in FEET
        }
        hand_w = cfg.hands.weight * np.array([1, 1, 1, *(3 * [cfg.hand_orientation_scale])])
        self.hands = {
            hand: FrameTask(hand, kp=cfg.hands.kp, kd=cfg.hands.kd, weight=hand_w, name=f"{hand.split('_')[0]}_hand")
            for hand in HANDS
        }
        for task in self.hands.values():
            task.enabled = False
        self.pelvis = OrientationTask(
            "pelvis", kp=cfg.pelvis.kp, kd=cfg.pelvis.kd, weight=cfg.pelvis.weight, name="pelvis"
        )
        self.posture = PostureTask(robot.na, kp=cfg.posture.kp, kd=cfg.posture.kd, weight=cfg.posture.weight)
        #: The balance-only fallback's joint term: damping only (kp 0), the standing posture's damping and weight.
        self._joint_damping = PostureTask(robot.na, kp=0.0, kd=self._standing_posture_kd, weight=cfg.posture.weight,
                                          name="joint_damping")
        am = cfg.angular_momentum
        self.angular_momentum = AngularMomentumTask(kd=10.0 if am.kd is None else am.kd, weight=am.weight)
        self.angular_momentum.enabled = am.weight > 0
        self.tasks: dict[str, Task] = {
            t.name: t
            for t in (self.com, *self.feet.values(), *self.hands.values(), self.pelvis, self.posture,
                      self.angular_momentum)
        }
        self._stance = (True, True)
        #: A swinging foot's weight is ``feet.weight`` times this (a gait may stiffen it: GaitTracker).
        self.swing_weight_scale = 1.0
        self._apply_foot_weights()
        #: Posture gains before the per-arm scaling of active hands (see set_posture_gains).
        self._posture_base = (self.posture.kp.copy(), self.posture.kd.copy(), self.posture.weights.copy())
        self._arm_joints = {
            hand: [
                i
                for i, j in enumerate(ACTUATED_JOINTS)
                if j.startswith(hand.split("_")[0]) and any(k in j for k in ("shoulder", "elbow", "wrist"))
            ]
            for hand in HANDS
        }

    # ------------------------------------------------------------------ planner-facing
    @property
    def stance(self) -> tuple[bool, bool]:
        """``(left, right)``: which feet are in contact (their four points carry force)."""
        return self._stance

    def set_stance(self, left: bool, right: bool) -> None:
        if not (left or right):
            raise ValueError("set_stance: at least one foot must be in contact")
        stance = (bool(left), bool(right))
        if stance != self._stance:
            self._stance = stance
            self._apply_foot_weights()

    def _apply_foot_weights(self) -> None:
        """A foot in contact gets ``stance_foot_weight``, a swinging one ``feet.weight`` x ``swing_weight_scale``."""
        cfg = self.config
        for task, loaded in zip(self.feet.values(), self._stance, strict=True):
            task.set_weight(cfg.stance_foot_weight if loaded else cfg.feet.weight * self.swing_weight_scale)

    def set_hand_active(self, hand: str, active: bool) -> None:
        """Switch the task of ``hand`` (a name in ``HANDS``) on or off; an active hand's arm joints get their
        posture stiffness scaled by ``reach_posture_scale`` and their posture weight and damping capped at the
        standing ones (a stiffer walking posture would otherwise hold the arm against the hand)."""
        if hand not in self.hands:
            raise ValueError(f"unknown hand {hand!r}; valid: {list(self.hands)}")
        self.hands[hand].enabled = bool(active)
        self._apply_posture_gains()

    def set_posture_gains(self, kp: ArrayLike, kd: ArrayLike, weight: ArrayLike) -> None:
        """Per-joint posture gains and weights (na,) before the active-hand scaling, e.g. a stiffer upper body
        while walking."""
        n = self.robot.na
        kp, kd, w = (np.broadcast_to(np.asarray(x, dtype=float), (n,)).copy() for x in (kp, kd, weight))
        self.posture.set_gains(kp, kd)  # validates
        self.posture.set_weight(w)
        self._posture_base = (kp, kd, w)
        self._apply_posture_gains()

    @property
    def _standing_posture_kd(self) -> float:
        cfg = self.config.posture
        return 2.0 * math.sqrt(cfg.kp) if cfg.kd is None else cfg.kd

    @property
    def posture_gains(self):
        """``(kp, kd, weight)`` (na,) copies of the posture gains before the active-hand scaling."""
        return tuple(x.copy() for x in self._posture_base)

    def _apply_posture_gains(self) -> None:
        kp, kd, w = (x.copy() for x in self._posture_base)
        for name, task in self.hands.items():
            if task.enabled:  # the hand owns its arm: posture only damps it, with the standing gains at most
                arm = self._arm_joints[name]
                kp[arm] *= self.config.reach_posture_scale
                w[arm] = np.minimum(w[arm], self.config.posture.weight)
                kd[arm] = np.minimum(kd[arm], self._standing_posture_kd)
        self.posture.set_gains(kp, kd)
        self.posture.set_weight(w)

    def attach_timer(self, timer: StageTimer | None) -> None:
        """Charge this controller's stages (tasks, QP build, solve, check) to ``timer`` (None: untimed)."""
        self.timer = self.qp.timer = timer

    def replace_task(self, task: Task) -> None:
        """Put ``task`` in place of the task of the same name (e.g. a DCM-driven CoM task for ``com``)."""
        if task.name not in self.tasks:
            raise ValueError(f"no task named {task.name!r} to replace; tasks: {list(self.tasks)}")
        self.tasks[task.name] = task
        if task.name == "com":
            self.com = task

    def task(self, name: str) -> Task:
        try:
            return self.tasks[name]
        except KeyError:
            raise ValueError(f"unknown task {name!r}; valid tasks: {list(self.tasks)}") from None

    def hold_current(self, state: RobotState, posture: ArrayLike | None = None) -> None:
        """References at the present state: CoM, feet, hands and pelvis where they are (pelvis upright, its yaw
        kept), posture ``posture`` (na,) or the present joints; stance both feet; warm start forgotten."""
        robot = self.robot
        robot.update(state.q, state.v)
        self.com.set_reference(robot.com(robot.q))
        for foot, task in self.feet.items():
            task.set_reference(robot.fk_frame(robot.q, sole_frame_name(foot)))
        for hand, task in self.hands.items():
            task.set_reference(robot.fk_frame(robot.q, hand))
        yaw = pin.rpy.matrixToRpy(robot.fk_frame(robot.q, "pelvis").rotation)[2]
        self.pelvis.set_reference(pin.rpy.rpyToMatrix(0.0, 0.0, yaw))
        self.posture.set_reference(robot.q[7:] if posture is None else posture)
        self._stance = (True, True)
        self._apply_foot_weights()
        self.qp.reset()

    # ------------------------------------------------------------------ tick
    def compute(self, state: RobotState, *, model_updated: bool = False) -> WbcSolution:
        """One control tick at ``state``: model update, task terms, QP (with its fallbacks). ``model_updated``:
        the caller has just run ``robot.update(state.q, state.v)`` (it is not run twice)."""
        robot = self.robot
        if not model_updated:
            robot.update(state.q, state.v)
        t = time.perf_counter()
        enabled = [task for task in self.tasks.values() if task.enabled]
        rows = self.qp.rows
        if rows is not None:  # the compiled core forms the task rows (Task.add_rows)
            rows.clear_rows(robot.q, robot.v)
            for task in enabled:
                task.add_rows(rows, robot)
            terms = None
        else:
            terms = [task.compute(robot) for task in enabled]
        if self.timer is not None:
            self.timer.add(TASKS, t)
        return self.qp.solve(terms, self.contacts.point_mask(self._stance), self._balance_terms)

    def _balance_terms(self) -> list:
        """The QP terms of balance alone (the fallback when the full QP fails): CoM, feet and pelvis as they are,
        and every joint damped (no posture target, no hands)."""
        robot = self.robot
        self._joint_damping.set_reference(robot.q[7:])
        balance = (self.com, *self.feet.values(), self.pelvis, self._joint_damping)
        return [task.compute(robot) for task in balance]

