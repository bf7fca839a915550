"""The control loop on the simulator: every physics step (2 ms) one whole-body-controller tick, then ``mj_step``.

Tick = state read (:meth:`G1Sim.read_state`: bridge + Pinocchio update, once per physics step) -> tasks -> QP build
and solve -> ``ctrl`` write; it is timed as a whole for the diagnostics, and stage by stage in
``sim.timer``. The MuJoCo timestep equals the
controller's ``dt``: one QP per physics step, with the torque held over it (zero-order hold).
"""

from __future__ import annotations

import time

from controllers.diagnostics import QPStats
from controllers.qp import WbcSolution
from controllers.state import RobotState
from controllers.timing import TORQUE_WRITE
from controllers.wbc import WholeBodyController
from g1_locomanip_env.sim import G1Sim

__all__ = ["WbcLoop"]


class WbcLoop:
    def __init__(self, sim: G1Sim, controller: WholeBodyController) -> None:
        if controller.robot is not sim.robot:
            raise ValueError("the controller must run on the sim's robot model (WholeBodyController(sim.robot, ...))")
        if abs(sim.timestep - controller.config.dt) > 1e-12:
            raise ValueError(f"MuJoCo timestep {sim.timestep} s must equal the controller dt {controller.config.dt} s")
        self.sim, self.controller = sim, controller
        controller.attach_timer(sim.timer)  # the controller's stages go to the sim's per-stage timer
        self.stats = QPStats()
        self.last: WbcSolution | None = None
        self._passes0 = sim.robot.update_count

    @property
    def pinocchio_passes_per_tick(self) -> float:
        """Pinocchio passes (robot model updates, by anyone) per tick since this loop was made: 1 when every
        consumer of a physics step shares its state read; planners' passes (IK plans, payload changes) add a
        little."""
        return (self.sim.robot.update_count - self._passes0) / max(self.stats.ticks, 1)

    def tick(self, state: RobotState | None = None, *, read_ms: float = 0.0) -> WbcSolution:
        """One controller tick: read the state, solve, write the torques (not stepping the physics). A caller that
        has read ``state`` already (:meth:`G1Sim.read_state`, the model updated at it) passes it in, with the time
        that took (``read_ms``, added to the recorded tick time so a tick always spans state read to ctrl)."""
        t0 = time.perf_counter()
        if state is None:
            state = self.sim.read_state()
        sol = self.controller.compute(state, model_updated=True)
        t = time.perf_counter()
        self.sim.bridge.write_torques(self.sim.data, sol.tau)
        t = self.sim.timer.add(TORQUE_WRITE, t)
        self.stats.record(sol, (t - t0) * 1e3 + read_ms)
        self.last = sol
        return sol

    def step(self) -> WbcSolution:
        """Tick, then advance the physics by one timestep."""
        sol = self.tick()
        self.sim.step_physics()
        return sol
