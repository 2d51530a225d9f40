"""Differential IK: one QP over joint velocities per control tick.

Structure follows pink/mink: a read-only :class:`Configuration` (q, previous dq,
EE kinematics), small :class:`Task` classes (``compute_error`` /
``compute_jacobian``) making the cost, small :class:`Limit` classes
(``compute_qp_inequalities(configuration, dt)``) making HARD constraints:

- joint position limits as velocity bounds with a braking margin,
- joint velocity limits, joint acceleration limits,
- a workspace box and half-spaces on the EE position, linearised per tick,
  with a braking margin so the wall can always be respected.

These objects define the QP (:meth:`DiffIK.problem`); in the control path the
same numbers come from one compiled call (:mod:`teledex_rt.ik.kernel`, tested
equal). The QP is solved by proxsuite's dense solver (warm-started, tight eps) in the
hot path; :meth:`QPProblem.solve_reference` solves the same problem through
qpsolvers (daqp) as the solver-agnostic reference the tests cross-check. A
failed or infeasible solve degrades to a safe command (decelerate within the
limits), never NaN, and is counted.


The package, one idea a file: :mod:`.model` (the robot's kinematics and limits), :mod:`.tasks`,
:mod:`.limits`, :mod:`.solver` (the QP, :class:`DiffIK`), :mod:`.kernel` (the compiled assembly).
"""

from .limits import (Inequalities, JointAccelerationLimit, JointPositionLimit, JointVelocityLimit, Limit,
                     WorkspaceLimit)
from .model import EEKinematics, KinematicModel
from .solver import DiffIK, IKResult, IKStatus, QPProblem, SolverError
from .tasks import Configuration, FrameTask, Objective, PostureTask, Task

__all__ = ["Configuration", "DiffIK", "EEKinematics", "FrameTask", "IKResult", "IKStatus", "Inequalities",
           "JointAccelerationLimit", "JointPositionLimit", "JointVelocityLimit", "KinematicModel", "Limit",
           "Objective", "PostureTask", "QPProblem", "SolverError", "Task", "WorkspaceLimit"]
