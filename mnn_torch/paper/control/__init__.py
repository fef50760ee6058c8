"""Closed-loop control near singularities: experiment E3 (paper section 4, Figs. 6-8).

Where each part lives:

    plant.py        the ideal plant q_ddot = tau (semi-implicit Euler), the
                    plant protocol and :func:`simulate`, the closed-loop run
    controllers.py  the desired path and the control laws: RMRC (eq. 11), DLS,
                    the pseudo-inverse rate (eq. 1) and the neural position
                    controller; plain arrays and gains, no config objects
    experiment.py   the E3 cases from the config: plant, controllers, initial
                    posture, the runs and their metrics
    sim_mujoco.py   the physics plant: the arm as a generated MJCF in MuJoCo,
                    or a URDF through MuJoCo's loader (imported only when a
                    plant is mujoco)
    circle.py       URDF arms: the tip around a Cartesian circle (eval.circle),
                    learned IK + joint PD, exact IK + PD, DLS rate control

The names below are re-exported so ``from mnn_torch.paper.control import RMRC``
works.
"""

from .controllers import DLS, RMRC, Compensated, LinePath, NeuralController, PseudoInverse, samples_at_step
from .experiment import (
    CONTROLLERS,
    CaseResult,
    case_path,
    exact_inverse,
    initial_posture,
    make_controllers,
    make_plant,
    plant_info,
    oscillation_hz,
    path_conditioning,
    run_case,
    segment_distance,
    trace_metrics,
)
from .plant import IdealPlant, SimResult, simulate

__all__ = [
    "samples_at_step",
    "CONTROLLERS",
    "LinePath",
    "SimResult",
    "IdealPlant",
    "CaseResult",
    "RMRC",
    "DLS",
    "PseudoInverse",
    "NeuralController",
    "Compensated",
    "case_path",
    "make_controllers",
    "make_plant",
    "plant_info",
    "exact_inverse",
    "initial_posture",
    "simulate",
    "segment_distance",
    "oscillation_hz",
    "trace_metrics",
    "path_conditioning",
    "run_case",
]
