"""The IK's QP and its solver: :class:`DiffIK` composes the tasks and limits into one QP a tick (compiled
assembly, :mod:`teledex_rt.ik.kernel`), solved by proxsuite wherever no cheap certificate of the solution
holds (where no constraint binds, the cost's own minimum is the solution; where the rows the last
constrained QP held at a bound are held again, the KKT point on them is:
:func:`~teledex_rt.ik.kernel.certified_minimum`); :class:`QPProblem` is the same QP as numbers, with a
qpsolvers reference solve."""

from __future__ import annotations

import enum
import logging
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..config import ControllerConfig
from ..errors import ConfigError, TeledexError
from ..types import readonly as _readonly
from . import kernel as ik_kernel
from .limits import JointAccelerationLimit, JointPositionLimit, JointVelocityLimit, Limit, WorkspaceLimit
from .model import EEKinematics, KinematicModel
from .tasks import Configuration, FrameTask, PostureTask, Task, nonnegative

log = logging.getLogger(__name__)


class SolverError(TeledexError):
    """The QP backend is missing or misbehaves (not raised in the control path)."""


@dataclass(frozen=True)
class QPProblem:
    """min 1/2 x^T H x + g^T x  s.t.  l <= C x <= u,  lb <= x <= ub."""

    H: np.ndarray
    g: np.ndarray
    C: np.ndarray
    l: np.ndarray
    u: np.ndarray
    lb: np.ndarray
    ub: np.ndarray

    def solve_reference(self, solver: str = "daqp") -> np.ndarray | None:
        """Solve with qpsolvers (the solver-agnostic reference); None if it fails."""
        import qpsolvers

        finite_u = np.isfinite(self.u)
        finite_l = np.isfinite(self.l)
        G = np.vstack([self.C[finite_u], -self.C[finite_l]])
        h = np.concatenate([self.u[finite_u], -self.l[finite_l]])
        try:
            return qpsolvers.solve_qp(self.H, self.g, G, h, lb=self.lb, ub=self.ub, solver=solver)
        except Exception as exc:  # noqa: BLE001 - any backend failure means "no reference"
            log.debug("reference solve failed: %s", exc)
            return None


class IKStatus(enum.Enum):
    OK = "ok"  #: solved
    FALLBACK = "fallback"  #: solver failed or infeasible: decelerating within the limits


class IKResult(NamedTuple):
    """One tick of the IK.

    Attributes:
        dq: Joint velocity to apply for dt (n,) [rad/s], within every limit.
        q: q + dq dt (n,) [rad], within the position limits.
        status: OK or FALLBACK.
        solve_time: Time spent in the QP solver [s].
        compute_time: Time spent in the whole step [s].
    """

    dq: np.ndarray
    q: np.ndarray
    status: IKStatus
    solve_time: float
    compute_time: float


class DiffIK:
    """The differential-IK QP for one robot (validated once; the step never raises).

    Args:
        model: The robot's kinematics.
        config: The controller file (weights, gains, workspace).
        dt: Control period [s].
    """

    def __init__(self, model: KinematicModel, config: ControllerConfig, dt: float):
        from proxsuite import proxqp

        self.model = model
        self.dt = dt
        ik = config.ik
        self.frame_task = FrameTask(ik.position_weight, ik.orientation_weight, min(ik.gain, 1.0 / dt))
        self.posture_task = PostureTask(model.home, ik.posture_weight, ik.posture_gain)
        self._damping = float(nonnegative("ik.damping", ik.damping))
        self._hold_deceleration = float(nonnegative("ik.hold_deceleration", ik.hold_deceleration))
        self.workspace = WorkspaceLimit(config.workspace)
        self.box_limits: tuple[Limit, ...] = (
            JointVelocityLimit(model.velocity),
            JointAccelerationLimit(model.acceleration, model.jerk),
            JointPositionLimit(model.lower, model.upper, model.acceleration),
        )
        n = model.n
        self._n = n
        self._zero3 = _readonly(np.zeros(3))
        self._eye3 = _readonly(np.eye(3))
        self._pack_constants()  # the compiled kernels' constants (see kernel.assemble) ...
        # ... and their output, one buffer (proxsuite copies what it is given). One set of
        # inequality rows for proxsuite: the k workspace rows, then the joint box as identity
        # rows (faster than proxsuite's own box argument here). H, g, C, lu and
        # the row slices below are views of it.
        k = self.workspace.rows
        self._out, self._H, self._g, self._C, self._lu = ik_kernel.pack_outputs(n, k + n)
        self._C[k:] = np.eye(n)
        self._l_all, self._u_all = self._lu
        self._C_ws = self._C[:k]
        self._l, self._u = self._lu[0, :k], self._lu[1, :k]
        self._lb, self._ub = self._lu[0, k:], self._lu[1, k:]
        self._proxqp = proxqp
        self._SOLVED = proxqp.QPSolverOutput.PROXQP_SOLVED
        self.reset()
        # The same QP with slack on the workspace rows: used only when the hard one is infeasible
        # (the joints cannot brake the EE in time; joint limits stay hard, the wall is missed by
        # the least the physics allows). Penalty: SLACK_WEIGHT * ||s||^2 + SLACK_WEIGHT * sum(s).
        k = self.workspace.rows
        self._qp_soft = proxqp.dense.QP(n + k, 0, 2 * k, True)
        self._qp_soft.settings.eps_abs = 1e-7  # the 1e6 slack weight makes 1e-9 needlessly hard
        self._qp_soft.settings.eps_rel = 0.0
        self._qp_soft.settings.max_iter = 1000
        self._qp_soft.settings.verbose = False
        self._eye = _readonly(np.eye(n))
        self._tasks: tuple[Task, ...] = (self.frame_task, self.posture_task)
        self._limits: tuple[Limit, ...] = (*self.box_limits, self.workspace)
        self._compose()
        self._x_cert = np.zeros(n)  #: the last certified solution (see _solve) ...
        self._z_cert = np.zeros(k + n)  #: ... and its multipliers: proxsuite's warm start after it
        self.failures = 0
        self.soft_solves = 0
        self.solves = 0  #: QPs given to proxsuite (the hard one)
        self.free_solves = 0  #: QPs whose unconstrained minimum was feasible: solved without proxsuite
        self.active_set_solves = 0  #: QPs solved on a guessed set of binding rows, certified: without proxsuite
        self.polished = 0  #: proxsuite's answers made exact on the rows they held (see kernel.polish)

    def _pack_constants(self) -> None:
        m = self.model
        self._const = ik_kernel.pack_constants(self.dt, m.upper, m.lower, m.acceleration, m.velocity,
                                               self.workspace.walls(), self._damping,
                                               self.dt * self._hold_deceleration, self.workspace.brake)

    @property
    def damping(self) -> float:
        """Weight of || dq ||^2 in the cost (>= 0)."""
        return self._damping

    @damping.setter
    def damping(self, value: float) -> None:
        self._damping = float(nonnegative("DiffIK.damping", value))
        self._pack_constants()

    @property
    def hold_deceleration(self) -> float:
        """While holding, the share of each joint's acceleration limit the brake uses, in [0, 1]."""
        return self._hold_deceleration

    @hold_deceleration.setter
    def hold_deceleration(self, value: float) -> None:
        self._hold_deceleration = float(nonnegative("DiffIK.hold_deceleration", value))
        self._pack_constants()

    def reset(self) -> None:
        """Forget the warm start (a fresh solver): replays start identical."""
        self._qp = self._proxqp.dense.QP(self.model.n, 0, self.workspace.rows + self.model.n, False)
        s = self._qp.settings
        # Tolerances: proxsuite's default eps_abs 1e-5 can return the previous (warm) solution
        # unchanged. 1e-9 absolute, plus 1e-12 relative (at weights of 1e6 the residuals stall
        # near 1e-9 on an exact solution).
        s.eps_abs = 1e-9
        s.eps_rel = 1e-12
        # The primal proximal step rho (default 1e-6): a warm-started iteration leaves a dual
        # residual of about rho * |change of dq|, so at 1e-6 a tick may need a second iteration
        # to reach eps_abs; at 1e-9 one does it (the arm bench reports iterations per solve), nearer the exact solution (H >= damping
        # > 0 keeps the factorisation well posed). With so small a step the residuals alone can
        # pass a wrong active set (every joint at its bound, seen against daqp on random states):
        # the duality-gap test closes that (tests/test_ik.py compares with daqp).
        s.default_rho = self.PROX_RHO
        s.check_duality_gap = True
        s.eps_duality_gap_abs = 1e-8
        s.eps_duality_gap_rel = 1e-9
        s.max_iter = 200
        s.initial_guess = self._proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        s.verbose = False
        self._initialized = False
        self._warm_from_cert = False  #: the last QP was certified: warm-start proxsuite from its (x, z)
        self._dq_prev: np.ndarray | None = None  #: the dq of the previous step (its acceleration: the jerk limit)
        #: the rows the last constrained QP held at a bound (+1 upper, -1 lower): the next one's first guess
        self._active = np.zeros(self.workspace.rows + self.model.n, np.int8)

    def configuration(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray | None = None) -> Configuration:
        return Configuration(q, dq, self.model.kinematics(q), ddq)

    def previous_acceleration(self, dq: np.ndarray) -> np.ndarray | None:
        """The joint acceleration [rad/s^2] that brought the previous step to ``dq`` (None after reset)."""
        return None if self._dq_prev is None else (dq - self._dq_prev) * (1.0 / self.dt)

    @property
    def tasks(self) -> tuple[Task, ...]:
        """The QP's objectives. Assign a new tuple to change them (checked then, not in the step):
        ``ik.tasks = (*ik.tasks, MyTask())``."""
        return self._tasks

    @tasks.setter
    def tasks(self, value) -> None:
        self._replace("_tasks", value)

    def _replace(self, attr: str, value) -> None:
        """Set ``attr`` to ``tuple(value)`` and compose; a definition error leaves it as it was."""
        old = getattr(self, attr)
        setattr(self, attr, tuple(value))
        try:
            self._compose()
        except BaseException:
            setattr(self, attr, old)
            raise

    @property
    def limits(self) -> tuple[Limit, ...]:
        """Its hard limits. Assign a new tuple to add one (a box on dq: its G None); the built-in ones
        (the robot's own joint limits and the workspace) cannot be removed."""
        return self._limits

    @limits.setter
    def limits(self, value) -> None:
        self._replace("_limits", value)

    def _compose(self) -> None:
        """What the step assembles, from :attr:`tasks` and :attr:`limits` (at each assignment of either)."""
        for i, t in enumerate(self.tasks):
            if not isinstance(t, Task):
                raise ConfigError("DiffIK.tasks", t, "Task objects (compute_qp_objective)")
            if getattr(t, "weight", None) is not None:  # (the built-in tasks check theirs when set)
                nonnegative(f"DiffIK.tasks[{i}].weight ({type(t).__name__})", t.weight)
        builtin = (*self.box_limits, self.workspace)
        for lim in builtin:
            if not any(lim is x for x in self.limits):
                raise ConfigError("DiffIK.limits", type(lim).__name__, "every built-in limit kept (the robot's own "
                                  "position, velocity, acceleration limits and the workspace): add, do not remove")
        extra_limits = tuple(x for x in self.limits if x not in builtin)
        home = self.configuration(self.model.home, np.zeros(self.model.n)) if extra_limits else None
        for lim in extra_limits:
            if not isinstance(lim, Limit) or lim.compute_qp_inequalities(home, self.dt).G is not None:
                raise ConfigError("DiffIK.limits", lim, "Limit objects whose inequalities are a box on dq (G None); "
                                  "walls in Cartesian space: [workspace] halfspaces")
        self._extra_tasks = tuple(t for t in self.tasks if t is not self.frame_task and t is not self.posture_task)
        self._extra_limits = extra_limits
        # a built-in task taken out of the tuple: the kernel reads zero weights for it
        self._frame_terms = self.frame_task.terms if self.frame_task in self.tasks else _readonly(
            np.zeros(ik_kernel.FRAME_SIZE))
        self._posture_terms = self.posture_task.terms if self.posture_task in self.tasks else _readonly(
            np.zeros(self.posture_task.terms.size))

    def _extras(self, configuration: Configuration, tracking: bool) -> None:
        """The other tasks' objectives and the other limits' boxes, into the assembled QP."""
        if tracking:
            for t in self._extra_tasks:
                obj = t.compute_qp_objective(configuration)
                self._H += obj.H
                self._g += obj.c
        for lim in self._extra_limits:
            ineq = lim.compute_qp_inequalities(configuration, self.dt)  # a box on dq (checked in _compose)
            lo, hi = np.maximum(self._lb, ineq.lower), np.minimum(self._ub, ineq.upper)
            ok = lo <= hi  # an empty box: the robot's own limits win
            self._lb[ok], self._ub[ok] = lo[ok], hi[ok]

    def _box(self, configuration: Configuration) -> tuple[np.ndarray, np.ndarray]:
        """Bounds on dq: the intersection of the three joint limits (``box_limits``).

        Where the state left the feasible set (started outside the limits, or a real robot
        lagging) the bounds cross: there the acceleration limit wins and the joint heads back
        as fast as allowed.
        """
        vel, acc, pos = (lim.compute_qp_inequalities(configuration, self.dt) for lim in self.box_limits)
        slo, shi = np.maximum(vel.lower, pos.lower), np.minimum(vel.upper, pos.upper)  # where the joint may go
        lo, hi = np.maximum(slo, acc.lower), np.minimum(shi, acc.upper)
        bad = lo > hi
        x = np.clip(np.clip(0.0, slo, np.maximum(slo, shi)), acc.lower, acc.upper)
        return np.where(bad, x, lo), np.where(bad, x, hi)

    def problem(self, configuration: Configuration, tracking: bool = True) -> QPProblem:
        """The QP of this tick from its definitions: the tasks' objectives and the limits' inequalities.

        Cost: sum over tasks of || sqrt(W) (J dq - e) ||^2 + damping || dq ||^2 (tracking False:
        || dq ||^2 in a box of gentler deceleration, i.e. brake toward rest). The control path
        computes the same numbers in one compiled call (:meth:`compiled_problem`; tests compare).
        """
        if tracking:
            H, g = self.damping * self._eye, np.zeros(self.model.n)
            for task in self.tasks:
                obj = task.compute_qp_objective(configuration)
                H = H + obj.H
                g = g + obj.c
        else:
            H = self._eye
            g = np.zeros(self.model.n)
        lb, ub = self._box(configuration)
        if not tracking:
            d = self.model.acceleration * self.dt * self.hold_deceleration
            lb = np.minimum(np.maximum(lb, configuration.dq - d), ub)
            ub = np.maximum(np.minimum(ub, configuration.dq + d), lb)
        for lim in self._extra_limits:
            ineq = lim.compute_qp_inequalities(configuration, self.dt)
            lo, hi = np.maximum(lb, ineq.lower), np.minimum(ub, ineq.upper)
            lb, ub = np.where(lo <= hi, lo, lb), np.where(lo <= hi, hi, ub)
        ws = self.workspace.compute_qp_inequalities(configuration, self.dt)
        return QPProblem(H, g, ws.G, ws.lower, ws.upper, lb, ub)

    def _assemble(self, configuration: Configuration, tracking: bool) -> None:
        """The compiled QP assembly into the solver buffers."""
        self._assemble_at(configuration.q, configuration.dq, configuration.ee, tracking, configuration.ddq)

    def _assemble_at(self, q: np.ndarray, dq: np.ndarray, ee: EEKinematics, tracking: bool,
                     ddq: np.ndarray | None) -> None:
        if tracking:
            rot_err, jlog = self.frame_task.orientation_error(ee.rotation)
        else:
            rot_err, jlog = self._zero3, self._eye3
        dv_lo, dv_hi = self.box_limits[1].window(ddq, self.dt)
        ik_kernel.assemble(ee.jacobian, ee.position, rot_err, jlog, q, dq, dv_lo, dv_hi, tracking,
                           self._frame_terms, self._posture_terms, self._const, self._out)
        if self._extra_tasks or self._extra_limits:
            self._extras(Configuration(q, dq, ee, ddq), tracking)

    def compiled_problem(self, configuration: Configuration, tracking: bool = True) -> QPProblem:
        """The QP the control path solves (compiled assembly; equal to :meth:`problem`), as copies."""
        self._assemble(configuration, tracking)
        l = self._l.copy()
        l[l <= -ik_kernel.BIG] = -np.inf
        return QPProblem(self._H.copy(), self._g.copy(), self._C_ws.copy(), l, self._u.copy(),
                         self._lb.copy(), self._ub.copy())

    def step(self, q: np.ndarray, dq: np.ndarray, tracking: bool = True) -> IKResult:
        """One QP; the frame task's target must be set before. Never raises, never NaN."""
        t0 = time.perf_counter()
        ddq = None if self.model.jerk is None else self.previous_acceleration(dq)
        self._dq_prev = dq.copy() if self.model.jerk is not None else None
        self._assemble_at(q, dq, self.model.kinematics(q), tracking, ddq)
        lb, ub = self._lb, self._ub
        t1 = time.perf_counter()
        x = None
        if not tracking:
            # braking: the velocity nearest to rest in the (gentler) box, exact (0 once at rest),
            # unless it would push the EE through a wall: then the QP decides
            x = np.clip(0.0, lb, ub)
            Cx = self._C_ws @ x
            if (Cx > self._u).any() or (Cx < self._l).any():
                x = None
        if x is None:
            x = self._solve()
        t2 = time.perf_counter()
        status = IKStatus.OK
        q_next, dq_next = np.empty(self._n), np.empty(self._n)
        if x is None or not ik_kernel.integrate(x, lb, ub, q, self.dt, self._const, q_next, dq_next):  # _integrate inline
            status = IKStatus.FALLBACK
            self.failures += 1
            # decelerate: the velocity nearest to rest within the box (acceleration limits included)
            if not self._integrate(np.clip(0.0, lb, ub), lb, ub, q, q_next, dq_next):
                x = np.zeros(self.model.n)  # a NaN state: hold still
                self._integrate(x, x, x, np.nan_to_num(q), q_next, dq_next)
        return IKResult(dq_next, q_next, status, t2 - t1, time.perf_counter() - t0)

    def _integrate(self, x, lb, ub, q, q_next, dq_next) -> bool:
        """x clipped to [lb, ub], integrated for dt from q within the position limits (compiled)."""
        return ik_kernel.integrate(x, lb, ub, q, self.dt, self._const, q_next, dq_next)

    SLACK_WEIGHT = 1e6
    PROX_RHO = 1e-9  #: proxsuite's primal proximal parameter for the hard QP (see reset)

    def _solve(self) -> np.ndarray | None:
        """Solve the assembled QP: where a certificate holds, its certified solution (exact, no iteration:
        the cost's minimum where no constraint binds, most ticks; the KKT point on the rows that bind,
        where they are the last constrained QP's or a subset of the ones that minimum violates; the arm
        bench counts both); else proxsuite, hard workspace, else soft (joint limits always hard).
        proxsuite's warm start is the last certified solution and its multipliers (else its own last
        answer); its answer is polished to the exact KKT point of the rows it holds where that
        certifies, and those rows are the next guess."""
        how = ik_kernel.certified_minimum(self._out, self._active, self._x_cert, self._z_cert)
        if how != ik_kernel.CERT_NONE:
            self._warm_from_cert = True
            if how == ik_kernel.CERT_FREE:
                self.free_solves += 1
            else:
                self.active_set_solves += 1
            return self._x_cert
        x = self._solve_hard()
        self._warm_from_cert = False
        if x is not None:
            if ik_kernel.polish(self._out, x, self._active, self._x_cert, self._z_cert):
                self.polished += 1
                self._warm_from_cert = True
                return self._x_cert
        else:
            l = np.where(self._l <= -ik_kernel.BIG, -np.inf, self._l)
            x = self._solve_soft(QPProblem(self._H, self._g, self._C_ws, l, self._u, self._lb, self._ub))
            if x is not None:
                self.soft_solves += 1
        return x

    def _solve_soft(self, p: QPProblem) -> np.ndarray | None:
        n, k = len(p.g), len(p.l)
        H = np.zeros((n + k, n + k))
        H[:n, :n] = p.H
        H[n:, n:] = self.SLACK_WEIGHT * np.eye(k)
        g = np.concatenate([p.g, np.full(k, self.SLACK_WEIGHT)])
        I = np.eye(k)
        C = np.block([[p.C, -I], [p.C, I]])  # C dq - s <= u ;  C dq + s >= l
        big = 1e20
        l = np.concatenate([np.full(k, -big), np.maximum(p.l, -big)])
        u = np.concatenate([np.minimum(p.u, big), np.full(k, big)])
        lb = np.concatenate([p.lb, np.zeros(k)])
        ub = np.concatenate([p.ub, np.full(k, big)])
        qp = self._qp_soft
        try:
            qp.init(H, g, None, None, C, l, u, lb, ub)
            qp.solve()
        except Exception as exc:  # noqa: BLE001 - never raise in the control path
            log.warning("proxsuite failed (soft workspace): %s", exc)
            return None
        if qp.results.info.status != self._SOLVED:
            return None
        x = qp.results.x[:n]
        tol = 1e-6
        if not np.isfinite(x).all() or (x < p.lb - tol).any() or (x > p.ub + tol).any():
            return None
        return x.copy()

    def _solve_hard(self) -> np.ndarray | None:
        self.solves += 1
        qp = self._qp
        H, g, C, l, u = self._H, self._g, self._C, self._l_all, self._u_all
        try:
            if not self._initialized:
                qp.init(H, g, None, None, C, l, u)
                # the results' info and x follow the solver's memory: fetched once
                self._info, self._x = qp.results.info, qp.results.x
                self._initialized = True
            else:
                qp.update(H, g, None, None, C, l, u)  # the preconditioner kept (positional: cheaper than by keyword)
            if self._warm_from_cert:  # the last QP's exact (x, z): fresher than proxsuite's own last answer
                qp.solve(self._x_cert, None, self._z_cert)
            else:
                qp.solve()
        except Exception as exc:  # noqa: BLE001 - never raise in the control path
            log.warning("proxsuite failed: %s", exc)
            self._initialized = False
            return None
        info = self._info
        if info.status != self._SOLVED:
            log.debug("proxsuite status %s after %d iterations", info.status, info.iter)
            self._initialized = False  # start cold next time
            return None
        # accept only an x that satisfies the hard constraints up to 1e-6: proxsuite's primal
        # residual is the largest violation of its rows (workspace and joint box), unscaled (the
        # tests check it against the constraints); NaN fails the comparison, and integrate()
        # refuses NaN in x
        if not info.pri_res <= 1e-6:
            log.debug("proxsuite: rejected x (primal residual %.3g)", info.pri_res)
            return None
        return self._x  # a view of the solver's memory: used before the next solve
