"""Model-independent optimal control: control-limited iLQR and its building blocks.

* :func:`ilqr` -- iterative LQR with control limits (box-QP feedforward, Tassa 2014);
* :func:`box_qp` -- the projected-Newton box-constrained QP it relies on;
* :func:`rk4_discretize` -- RK4 step of continuous dynamics with exact Jacobians;
* :func:`direct_shooting` -- L-BFGS-B single shooting with an adjoint gradient, an
  independent check of iLQR optima;
* :func:`optimize` -- the paper's optimal-reaching cases (:mod:`cosim.optimal.cases`),
  with :func:`cosim.optimal.reproduce.reproduce` writing the §Evaluation report.

The problem contract (dynamics callable, :class:`QuadraticizedCost`) is defined in
:mod:`cosim.optimal.ilqr`.
"""

from cosim.optimal.boxqp import BoxQPResult, BoxQPStatus, box_qp
from cosim.optimal.cases import OptimalCase, optimize, reaching_metrics
from cosim.optimal.discretize import ShootingResult, direct_shooting, rk4_discretize
from cosim.optimal.ilqr import (
    Dynamics,
    FinalCostExpansion,
    ILQRResult,
    QuadraticCost,
    QuadraticizedCost,
    RunningCostExpansion,
    ilqr,
)
from cosim.optimal.task import Task, paper_task

__all__ = [
    "BoxQPResult",
    "BoxQPStatus",
    "Dynamics",
    "FinalCostExpansion",
    "ILQRResult",
    "OptimalCase",
    "QuadraticCost",
    "QuadraticizedCost",
    "RunningCostExpansion",
    "ShootingResult",
    "Task",
    "box_qp",
    "direct_shooting",
    "ilqr",
    "optimize",
    "paper_task",
    "reaching_metrics",
    "rk4_discretize",
]
