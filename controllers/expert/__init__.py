"""The scripted loco-manipulation expert's pure part: the state machine (numpy only)."""

from controllers.expert.state_machine import (
    FsmCommand,
    FsmConfig,
    FsmInputs,
    HandCommand,
    LocoManipStateMachine,
    Phase,
    TaskGeometry,
    grasp_point,
)

__all__ = [
    "FsmCommand",
    "FsmConfig",
    "FsmInputs",
    "HandCommand",
    "LocoManipStateMachine",
    "Phase",
    "TaskGeometry",
    "grasp_point",
]
