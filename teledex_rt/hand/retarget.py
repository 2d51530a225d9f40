"""The constrained fingertip-vector retargeter: human landmarks -> robot hand joints.

Per detection, with h the landmarks in the MANO wrist frame, s the scaling and
R the MANO wrist axes in the robot's base frame:

    min_q  sum_i w_i || v_i(q) - s R (h[b_i] - h[a_i]) ||^2             (VectorTask)
         + w_p sum_active ( |p_f(q) - p_t(q)| - d )^2                     (PinchTask)
         + lambda || q - q_ref ||^2                                       (regularisation)
    s.t.   lower <= q <= upper                                            (HARD)

with v_i(q) = p_task(q) - p_origin(q) the robot vectors [m] (Pinocchio). Two stages:

1. the *ideal* joints: trust-region Gauss-Newton from the previous ideal (q_ref), each
   step one box QP (the position limits intersected with the trust region), solved
   exactly by daqp (or proxsuite). A finger (an independent group of joints) left with
   an error above ``restart_above`` gets a second run from the best match of a table of
   random configurations when that match fits it at least twice better (local minima:
   a finger folded at the knuckle with its other joints pinned at their limits);
2. the *command*: inside the per-frame velocity box
   ``max(lower, q_prev - v dt) <= q <= min(upper, q_prev + v dt)`` around the previous
   command. When the ideal is outside it, the same Gauss-Newton runs inside that box
   (q_ref = q_prev) from the ideal clipped into it: the best tracking the velocity
   limit allows.

Every iterate is clipped into its box, so the output satisfies the position limits
(mimic joints' included) and the velocity limit exactly, never merely "up to the
solver's tolerance". Time per frame is bounded: at most ``2 x iterations +
command_iterations`` QPs (the second run only on a restart), each capped at
``qp_max_iter`` solver iterations, two Pinocchio passes per QP and one table look-up. The
real-time entry points never raise: bad input holds the previous joints, a lost hand
holds and then opens slowly toward home.
"""

from __future__ import annotations

import enum
import logging
import os
import time
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from .config import HandConfig, PinchSpec
from .kinematics import HandModel
from .landmarks import LandmarkError, _frame, check_landmarks

log = logging.getLogger(__name__)

#: A Gauss-Newton step predicted to lower the objective by less than this ends the run [m^2] ((30 um)^2).
PREDICTED_TOLERANCE = 1e-9


class RetargetStatus(enum.Enum):
    OK = "ok"  #: solved for a fresh detection
    REPEAT = "repeat"  #: a repeated detection: the previous joints, unchanged
    LOST = "lost"  #: no hand: holding the last fingers
    OPENING = "opening"  #: no hand for longer than lost.hold: opening toward home
    BAD_INPUT = "bad_input"  #: landmarks that are not a hand: holding (counts as lost time)
    SOLVER_FAILED = "solver_failed"  #: an internal failure: holding (logged)


@dataclass(frozen=True)
class RetargetResult:
    """One frame of the retargeter.

    Attributes:
        q: Commanded joints (n,) [rad] (read-only), always inside the limits.
        status: What happened (see :class:`RetargetStatus`).
        iterations: QPs solved this frame (0 when not solved).
        limited: The velocity limit held the command back from the ideal joints.
        restarted: A restart from the seed table improved some finger this frame.
        pinch: Names of the robot fingers pinching the thumb.
        cost: Objective of the ideal joints [m^2] (NaN when not solved).
        compute_time: Time spent in this call [s].
    """

    q: np.ndarray
    status: RetargetStatus
    iterations: int
    limited: bool
    restarted: bool
    pinch: tuple[str, ...]
    cost: float
    compute_time: float


# ----------------------------------------------------------------------------- tasks
class VectorTask:
    """Robot vectors origin->task matched to scaled human vectors a->b (all [[vectors]] at once)."""

    def __init__(self, model: HandModel, config: HandConfig):
        vs = list(config.vectors)
        for i, v in enumerate(vs):
            if v.origin == v.task:
                raise ConfigError(f"vectors[{i}].task", v.task, f"a link other than the origin ({v.origin})")
        self.origin = np.array([model.add_point(v.origin, f"vectors[{i}].origin") for i, v in enumerate(vs)])
        self.task = np.array([model.add_point(v.task, f"vectors[{i}].task") for i, v in enumerate(vs)])
        self.names = tuple(v.task for v in vs)
        self.human = np.array([v.human for v in vs])
        self.weight = np.array([v.weight for v in vs])
        self.sqrt_w = np.sqrt(self.weight)
        self.k = len(vs)
        self.rotation = config.input.wrist_rotation
        self.scaling = config.solver.scaling
        self.target = np.zeros((self.k, 3))
        #: (k, n) commanded joints each vector depends on
        self.joints = np.array([model.point_joints(o) | model.point_joints(t) for o, t in zip(self.origin, self.task)],
                               dtype=bool).reshape(self.k, model.n)

    def matrix(self, points: int) -> np.ndarray:
        """D (k, points): sqrt(w) (p_task - p_origin) = D @ P."""
        D = np.zeros((self.k, points))
        D[np.arange(self.k), self.task] += self.sqrt_w
        D[np.arange(self.k), self.origin] -= self.sqrt_w
        return D

    def human_vectors(self, h: np.ndarray) -> np.ndarray:
        """Human vectors (k, 3) [m] in the MANO wrist frame."""
        return h[self.human[:, 1]] - h[self.human[:, 0]]

    def set_target(self, h: np.ndarray) -> None:
        """Targets (k, 3) [m] from landmarks h (21, 3) in the MANO wrist frame [m]."""
        self.target = self.scaling * self.human_vectors(h) @ self.rotation.T

    def vectors(self, P: np.ndarray) -> np.ndarray:
        """Robot vectors (k, 3) [m] from point positions P."""
        return P[self.task] - P[self.origin]


class PinchTask:
    """Thumb-finger pinch with hysteresis.

    A pair becomes active when the human thumb-finger distance drops below
    ``close_below`` and stays active until it exceeds ``open_above``. An active
    pair adds the residual sqrt(w) (|p_finger - p_thumb| - d): the robot's tips
    are pulled to d apart even where the tip vectors alone leave them open (the
    tip vectors still decide where the pinch happens).
    """

    def __init__(self, model: HandModel, spec: PinchSpec):
        self.spec = spec
        self.enabled = spec.enabled and spec.weight > 0 and len(spec.fingers) > 0
        self.names = tuple(spec.fingers) if self.enabled else ()
        m = len(self.names)
        self.thumb = model.add_point(spec.thumb, "pinch.thumb") if self.enabled else 0
        self.fingers = np.array([model.add_point(f, f"pinch.fingers[{i}]") for i, f in enumerate(self.names)], dtype=int)
        for i, f in enumerate(self.fingers):
            if f == self.thumb:
                raise ConfigError(f"pinch.fingers[{i}]", self.names[i], f"a link other than pinch.thumb ({spec.thumb})")
        self.human_fingers = np.array(spec.human_fingers[:m], dtype=int)
        self.weight = spec.weight
        self.sqrt_w = np.sqrt(spec.weight)
        self.active = np.zeros(m, dtype=bool)
        self.human_distance = np.full(m, np.inf)
        #: (m, n) commanded joints each pair depends on
        self.joints = np.array([model.point_joints(self.thumb) | model.point_joints(f) for f in self.fingers],
                               dtype=bool).reshape(m, model.n)

    def matrix(self, points: int) -> np.ndarray:
        """D (m, points): p_finger - p_thumb = D @ P."""
        m = len(self.names)
        D = np.zeros((m, points))
        D[np.arange(m), self.fingers] += 1.0
        D[np.arange(m), self.thumb] -= 1.0
        return D

    def reset(self) -> None:
        self.active = np.zeros(len(self.names), dtype=bool)

    def update(self, h: np.ndarray) -> None:
        """Hysteresis and targets from landmarks h (21, 3) in the MANO wrist frame [m]."""
        if not self.enabled:
            return
        diff = h[self.human_fingers] - h[self.spec.human_thumb]
        dist = np.linalg.norm(diff, axis=1)
        self.human_distance = dist
        self.active = np.where(self.active, dist <= self.spec.open_above, dist < self.spec.close_below)

    def active_names(self) -> tuple[str, ...]:
        return tuple(n for n, a in zip(self.names, self.active) if a)

    def differences(self, P: np.ndarray) -> np.ndarray:
        """Robot thumb->finger vectors (m, 3) [m]."""
        return P[self.fingers] - P[self.thumb]


class TaskGroups:
    """Independent sub-problems: the commanded joints linked by the active tasks (union-find).

    With the palm fixed each finger's vector depends on that finger's joints only, so
    the Allegro splits into 4 groups (thumb, index, middle, ring); an active pinch merges
    the thumb with that finger. The objective is a sum over groups, so a restart can be
    accepted group by group.

    Attributes:
        joints: (G, n) bool, the joints of each group.
        vectors: (G, k) 0/1, the vectors of each group.
        pinch: (G, m_active) 0/1, the active pinch pairs of each group.
    """

    def __init__(self, vector_joints: np.ndarray, pinch_joints: np.ndarray, n: int):
        parent = list(range(n))

        def find(i: int) -> int:
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        masks = [m for m in list(vector_joints) + list(pinch_joints)]
        for m in masks:
            idx = np.flatnonzero(m)
            for j in idx[1:]:
                parent[find(int(j))] = find(int(idx[0]))
        roots = sorted({find(int(np.flatnonzero(m)[0])) for m in masks if m.any()})
        self.count = len(roots)
        self.joints = np.array([[find(j) == r for j in range(n)] for r in roots], dtype=bool).reshape(self.count, n)

        def member(ms) -> np.ndarray:
            return np.array([[float(m.any() and find(int(np.flatnonzero(m)[0])) == r) for m in ms] for r in roots]
                            ).reshape(self.count, len(ms))

        self.vectors = member(list(vector_joints))
        self.pinch = member(list(pinch_joints))


class SeedTable:
    """Random joint configurations inside the limits, with their robot vectors and pinch distances.

    A warm-started Gauss-Newton can stay in a poor local minimum (a finger folded at the
    knuckle with its other joints pinned at their limits, while the target wants it curled).
    When a finger's error stays above ``restart_above`` and a sample of this table fits
    that finger at least twice better, a second Gauss-Newton run starts from it.
    """

    def __init__(self, model: HandModel, vectors: VectorTask, pinch: PinchTask, samples: int, seed: int = 0):
        rng = np.random.default_rng(seed)
        Q = np.vstack([model.home, rng.uniform(model.lower, model.upper, (samples, model.n))])
        P = np.array([model.points(q) for q in Q])  # (S, points, 3)
        self.q = Q
        v = P[:, vectors.task] - P[:, vectors.origin]  # (S, k, 3)
        self.v_flat = np.ascontiguousarray(v.reshape(len(Q), -1))  # (S, 3k)
        self.v_sq = (v * v).sum(axis=2)  # (S, k)
        d = P[:, pinch.fingers] - P[:, [pinch.thumb]] if pinch.enabled else np.zeros((len(Q), 0, 3))
        self.pinch_dist = np.sqrt((d * d).sum(axis=2))  # (S, m)
        self._base: dict[int, np.ndarray] = {}

    def costs(self, groups: TaskGroups, vectors: VectorTask, pinch: PinchTask) -> np.ndarray:
        """Tracking cost (S, G) [m^2] of every sample for every group.

        sum_i w_i |v_si - t_i|^2 = sum_i w_i (|v_si|^2 + |t_i|^2) - 2 sum_i w_i v_si . t_i: one
        (S, 3k) x (3k, G) product per frame, the |v_si|^2 part cached per grouping.
        """
        wg = vectors.weight[:, None] * groups.vectors.T  # (k, G)
        base = self._base.get(id(groups))
        if base is None:
            base = self.v_sq @ wg
            self._base[id(groups)] = base
        t = vectors.target
        B = (-2.0 * t[:, :, None] * wg[:, None, :]).reshape(-1, groups.count)  # (3k, G)
        cost = base + self.v_flat @ B + (t * t).sum(axis=1) @ wg
        if pinch.active.any():
            ep = self.pinch_dist[:, pinch.active] - pinch.spec.distance
            cost += (pinch.weight * ep * ep) @ groups.pinch.T
        return cost


# ----------------------------------------------------------------------------- the box QP
QP_SOLVERS = ("daqp", "proxsuite")


class BoxQP:
    """min 1/2 x^T H x + g^T x  s.t.  lb <= x <= ub  (H positive definite, n small).

    Backends: ``"daqp"`` (dual active-set, exact to round-off; the default, the hand suite of
    ``teledex-rt bench`` times it) or ``"proxsuite"`` (proxsuite's dense solver,
    warm-started from its previous result, eps 1e-10; tried only when the
    unconstrained minimiser leaves the box). Either way at most ``max_iter`` solver
    iterations, and a failed solve falls back to the clipped unconstrained step
    (still inside the box, counted in :attr:`failures`).
    """

    def __init__(self, n: int, max_iter: int, backend: str = "daqp"):
        if backend not in QP_SOLVERS:
            raise ConfigError("retarget.qp_solver", backend, " | ".join(f'"{b}"' for b in QP_SOLVERS))
        self.n = n
        self.max_iter = max_iter
        self.backend = backend
        self._use_daqp = backend == "daqp"
        self.solves = 0
        self.failures = 0
        if backend == "daqp":
            import daqp
            from ctypes import c_int

            self._daqp = daqp.solve
            self._A = np.zeros((0, n))
            self._sense = np.zeros(n, dtype=c_int)
        else:
            from proxsuite import proxqp

            self._proxqp = proxqp
        self.reset()

    def reset(self) -> None:
        """Forget any warm start."""
        if self.backend != "proxsuite":
            return
        proxqp = self._proxqp
        self._qp = proxqp.dense.QP(self.n, 0, 0, True)
        s = self._qp.settings
        s.eps_abs = 1e-10  # proxsuite's default 1e-5 (even 1e-9) stops visibly short of the optimum here
        s.eps_rel = 0.0
        s.max_iter = self.max_iter
        s.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        s.verbose = False
        self._initialized = False

    def solve(self, H: np.ndarray, g: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
        """The minimiser, inside [lb, ub] (to the solver's 1e-6 primal tolerance; callers clip). Never raises."""
        self.solves += 1
        try:
            x = self._daqp_solve(H, g, lb, ub) if self._use_daqp else self._prox_solve(H, g, lb, ub)
        except Exception as exc:  # noqa: BLE001 - never raise in the real-time path
            log.warning("%s failed: %s", self.backend, exc)
            x = None
        if x is None:
            self.failures += 1
            try:
                x = np.linalg.solve(H, -g)
            except np.linalg.LinAlgError:
                x = np.zeros(self.n)
            if not np.isfinite(x).all():
                x = np.zeros(self.n)
            x = np.clip(x, lb, ub)
        return x

    def _daqp_solve(self, H, g, lb, ub):
        x, _, flag, _ = self._daqp(H, g, self._A, ub, lb, self._sense, iter_limit=self.max_iter)
        return x if flag in (1, 2) and np.isfinite(x).all() else None

    def _prox_solve(self, H, g, lb, ub):
        x = np.linalg.solve(H, -g)
        if (x >= lb).all() and (x <= ub).all():
            return x
        qp = self._qp
        if not self._initialized:
            qp.init(H, g, None, None, None, None, None, lb, ub)
            self._initialized = True
        else:
            qp.update(H, g, None, None, None, None, None, lb, ub, update_preconditioner=False)
        qp.solve()
        x = qp.results.x
        if qp.results.info.status != self._proxqp.QPSolverOutput.PROXQP_SOLVED or not np.isfinite(x).all():
            self._initialized = False
            return None
        return np.clip(x, lb, ub)


# ----------------------------------------------------------------------------- the retargeter
class Retargeter:
    """Human hand landmarks -> joints of one robot hand (validated once; ``retarget`` never raises).

    See the module doc for the problem solved. Build it from a hand file:
    ``Retargeter.from_config("allegro_right")``.

    Args:
        config: A hand file (:meth:`HandConfig.load`).

    Raises:
        ConfigError: a link, frame or joint of the file is not in the URDF (the message lists them).
        ModelError: the URDF cannot be found or loaded.

    Attributes:
        config: The hand file.
        model: Its kinematics (:class:`~teledex_rt.hand.kinematics.HandModel`).
        last: The last :class:`RetargetResult` (None before the first call).
        counts: Frames per :class:`RetargetStatus` since the last reset.
    """

    def __init__(self, config: HandConfig):
        self.config = config
        self.model = HandModel(config)
        self.vectors = VectorTask(self.model, config)
        self.pinch = PinchTask(self.model, config.pinch)
        s = config.solver
        self.iterations = s.iterations
        self.command_iterations = s.command_iterations
        self.regularization = s.regularization
        self.tolerance = s.tolerance
        self.trust_radius = s.trust_radius
        self.max_trust_radius = max(4.0 * s.trust_radius, float(np.max(self.model.upper - self.model.lower)))
        self.handedness = config.input.handedness
        self.input_frame = config.input.frame
        self.dt_default = 1.0 / config.input.rate
        self.max_dt = config.limits.max_dt
        self.lost_hold = config.lost.hold
        self.open_velocity = config.lost.open_velocity
        self._qp = BoxQP(self.model.n, s.qp_max_iter, s.qp_solver)
        self._reg = (s.regularization + s.damping) * np.eye(self.model.n)
        npts = len(self.model.point_names)
        self._npts = npts
        self._Dv = self.vectors.matrix(npts)
        self._Dv_m = self._Dv[:, self.model.moving_rows]  # the fixed points have no Jacobian
        self._Dp = self.pinch.matrix(npts)
        self._D_cache: dict[tuple, tuple] = {}
        self._groups_cache: dict[tuple, TaskGroups] = {}
        self._pinching = False
        self.restart_above = s.restart_above
        self.seeds = SeedTable(self.model, self.vectors, self.pinch, s.seeds) if s.seeds > 0 else None
        self.reset()

    @classmethod
    def from_config(cls, name_or_path: str | os.PathLike) -> "Retargeter":
        """Build from ``controllers/hands/<name>.toml`` or a .toml path.

        Raises:
            ConfigError: a field of the file is invalid (naming it, the value and what is allowed).
            ModelError: the URDF cannot be found or loaded.
        """
        return cls(HandConfig.load(name_or_path))

    # ------------------------------------------------------------------ properties
    @property
    def n(self) -> int:
        """Number of commanded joints."""
        return self.model.n

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Commanded joints, the order of every q."""
        return self.model.joint_names

    @property
    def lower(self) -> np.ndarray:
        """Lower position limits (n,) [rad] every output respects exactly."""
        return self.model.lower

    @property
    def upper(self) -> np.ndarray:
        """Upper position limits (n,) [rad] every output respects exactly."""
        return self.model.upper

    @property
    def velocity(self) -> np.ndarray:
        """Velocity limits (n,) [rad/s]: |q_k - q_(k-1)| <= velocity * dt."""
        return self.model.velocity

    @property
    def home(self) -> np.ndarray:
        """Open pose (n,) [rad]."""
        return self.model.home

    @property
    def q(self) -> np.ndarray:
        """The current command (n,) [rad] (a copy)."""
        return self._q.copy()

    @property
    def scaling(self) -> float:
        """Robot vector = scaling x human vector."""
        return self.vectors.scaling

    def set_scaling(self, scaling: float) -> None:
        """Change the human->robot scaling (e.g. from :func:`~teledex_rt.hand.calibrate_scaling`).

        Raises:
            ConfigError: outside [0.1, 10].
        """
        if not (isinstance(scaling, (int, float)) and np.isfinite(scaling) and 0.1 <= scaling <= 10.0):
            raise ConfigError("retarget.scaling", scaling, "a number in [0.1, 10.0]")
        self.vectors.scaling = float(scaling)

    def reset(self, q: np.ndarray | None = None) -> None:
        """Start over from q (default: home): pinch released, lost timer cleared, solver cold.

        Raises:
            ConfigError: q is not n finite numbers (it is clipped into the limits).
        """
        q0 = self.model.home if q is None else np.asarray(q, dtype=float)
        if q0.shape != (self.n,) or not np.isfinite(q0).all():
            raise ConfigError("q", q, f"{self.n} finite joint values [rad] ({', '.join(self.joint_names)})")
        self._q = np.clip(q0, self.lower, self.upper)
        self._q_ideal = self._q.copy()
        self._pending_dt = 0.0
        self._lost_time = 0.0
        self._last_t: float | None = None
        self.pinch.reset()
        self._qp.reset()
        self.last: RetargetResult | None = None
        self.counts = {s: 0 for s in RetargetStatus}
        self.restarts = 0

    # ------------------------------------------------------------------ geometry helpers
    def to_wrist(self, landmarks: np.ndarray, frame: str | None = None) -> np.ndarray:
        """Landmarks (21, 3) [m] -> MANO wrist frame, per ``frame`` ("world" | "wrist", default the file's).

        Raises:
            LandmarkError: landmarks that are not a hand, or an unknown frame.
        """
        frame = frame or self.input_frame
        p = check_landmarks(landmarks)
        if frame == "wrist":
            return p - p[0]  # tolerate a wrist not exactly at the origin
        if frame != "world":
            raise LandmarkError(f"frame = {frame!r} is invalid; allowed: \"world\" | \"wrist\"")
        return _frame(p, self.handedness).to_wrist(p)

    def robot_vectors(self, q: np.ndarray) -> np.ndarray:
        """Robot vectors (k, 3) [m] of the hand file's [[vectors]] at q, base frame."""
        return self.vectors.vectors(self.model.points(q))

    def target_vectors(self, wrist_landmarks: np.ndarray) -> np.ndarray:
        """Scaled human vectors (k, 3) [m] the retargeter asks for (landmarks in the wrist frame)."""
        h = np.asarray(wrist_landmarks, float)
        return self.vectors.scaling * self.vectors.human_vectors(h) @ self.vectors.rotation.T

    def vector_errors(self, q: np.ndarray, wrist_landmarks: np.ndarray) -> np.ndarray:
        """|robot vector - scaled human vector| (k,) [m] at q."""
        return np.linalg.norm(self.robot_vectors(q) - self.target_vectors(wrist_landmarks), axis=1)

    def pinch_distances(self, q: np.ndarray) -> np.ndarray:
        """Robot thumb-finger distances (m,) [m] of the [pinch] pairs at q (between their frames)."""
        if not self.pinch.enabled:
            return np.zeros(0)
        return np.linalg.norm(self.pinch.differences(self.model.points(q)), axis=1)

    # ------------------------------------------------------------------ the real-time path
    def retarget(self, landmarks: np.ndarray | None, *, new: bool = True, dt: float | None = None,
                 frame: str | None = None) -> np.ndarray:
        """One detection -> joints (n,) [rad], inside the limits. Never raises.

        Args:
            landmarks: (21, 3) [m] in ``frame``; None when no hand is seen.
            new: False for a repeated detection (the app repeats the last one in every pose frame):
                the previous joints are returned unchanged (its dt still counts for the next one).
            dt: Time since the previous call [s] (default 1 / input.rate per detection).
            frame: "world" (MediaPipe world landmarks, camera axes) or "wrist" (MANO wrist frame);
                default the hand file's input.frame.
        """
        return self.step(landmarks, new=new, dt=dt, frame=frame).q.copy()

    def retarget_sample(self, sample) -> np.ndarray:
        """A link :class:`~teledex_rt.link.Sample` -> joints: its world landmarks, repeat flag and time."""
        dt = None
        t = getattr(sample, "t", None)
        if t is not None and self._last_t is not None:
            dt = max(0.0, float(t) - self._last_t)
        if t is not None:
            self._last_t = float(t)
        wl = getattr(sample, "world_landmarks", None)
        return self.step(wl, new=bool(getattr(sample, "landmarks_new", True)), dt=dt, frame="world").q.copy()

    def step(self, landmarks: np.ndarray | None, *, new: bool = True, dt: float | None = None,
             frame: str | None = None) -> RetargetResult:
        """Like :meth:`retarget`, returning the whole :class:`RetargetResult`. Never raises."""
        t0 = time.perf_counter()
        try:
            res = self._step(landmarks, new, dt, frame, t0)
        except Exception as exc:  # noqa: BLE001 - the real-time path holds instead of raising
            log.warning("retargeting failed, holding the fingers: %s", exc)
            res = self._result(RetargetStatus.SOLVER_FAILED, t0)
        self.counts[res.status] += 1
        self.last = res
        return res

    def _result(self, status: RetargetStatus, t0: float, iterations: int = 0, limited: bool = False,
                cost: float = float("nan"), restarted: bool = False) -> RetargetResult:
        q = self._q.copy()
        q.flags.writeable = False
        return RetargetResult(q, status, iterations, limited, restarted, self.pinch.active_names(), cost,
                              time.perf_counter() - t0)

    def _step(self, landmarks, new: bool, dt: float | None, frame: str | None, t0: float) -> RetargetResult:
        if dt is not None:
            dt = float(dt)
            if not (np.isfinite(dt) and dt >= 0.0):
                dt = self.dt_default
        if landmarks is None:
            return self._lost(self.dt_default if dt is None else dt, RetargetStatus.LOST, t0)
        if not new:
            if dt is not None:
                self._pending_dt += dt
            return self._result(RetargetStatus.REPEAT, t0)
        try:
            h = self.to_wrist(landmarks, frame)
        except LandmarkError as exc:
            log.debug("bad landmarks: %s", exc)
            return self._lost(self.dt_default if dt is None else dt, RetargetStatus.BAD_INPUT, t0)
        step_dt = (self.dt_default if dt is None else dt) + self._pending_dt
        self._pending_dt = 0.0
        self._lost_time = 0.0
        iters, limited, cost, restarted = self._solve(h, min(step_dt, self.max_dt))
        return self._result(RetargetStatus.OK, t0, iters, limited, cost, restarted)

    def _lost(self, dt: float, status: RetargetStatus, t0: float) -> RetargetResult:
        self._lost_time += dt
        self._pending_dt = 0.0
        self.pinch.reset()
        if self._lost_time > self.lost_hold and self.open_velocity > 0.0:
            step = self.open_velocity * min(self._lost_time - self.lost_hold, dt)
            self._q = np.clip(self._q + np.clip(self.model.home - self._q, -step, step), self.lower, self.upper)
            if status is RetargetStatus.LOST:
                status = RetargetStatus.OPENING
        self._q_ideal = self._q.copy()  # a hand that comes back is solved from where the fingers are
        return self._result(status, t0)

    # ------------------------------------------------------------------ the solver
    def _set_targets(self, h: np.ndarray) -> None:
        """Targets of every task for landmarks h (wrist frame)."""
        vt, pt = self.vectors, self.pinch
        vt.set_target(h)
        pt.update(h)
        self._T = vt.sqrt_w[:, None] * vt.target
        self._pinching = bool(pt.active.any())
        key = tuple(pt.active)
        groups = self._groups_cache.get(key)
        if groups is None:
            groups = TaskGroups(vt.joints, pt.joints[pt.active], self.n)
            self._groups_cache[key] = groups
        self._groups = groups
        if self._pinching:
            key = tuple(pt.active)
            D = self._D_cache.get(key)
            if D is None:
                D = self._Dp[pt.active]
                D = (D, D[:, self.model.moving_rows])
                self._D_cache[key] = D
            self._Dpa, self._Dpa_m = D

    def _residuals(self, P: np.ndarray, Jm: np.ndarray | None):
        """Residual r [m] (3 rows per vector, then 1 per active pinch pair) and its Jacobian (rows, n) [m/rad].

        ``Jm`` holds the Jacobians of the moving points only (:meth:`HandModel.points_moving_jacobians`).
        Pinch rows: sqrt(w) (|p_finger - p_thumb| - distance), Jacobian sqrt(w) u^T (J_finger - J_thumb)
        with u the unit robot thumb->finger direction (tip frames never coincide in practice; guarded).
        """
        n = self.model.n
        r = (self._Dv @ P - self._T).ravel()
        J = None if Jm is None else (self._Dv_m @ Jm.reshape(len(Jm), -1)).reshape(-1, n)
        if self._pinching:
            pt = self.pinch
            d = self._Dpa @ P  # (m_a, 3)
            dist = np.sqrt((d * d).sum(axis=1))
            r = np.concatenate([r, pt.sqrt_w * (dist - pt.spec.distance)])
            if J is not None:
                u = d / np.maximum(dist, 1e-9)[:, None]
                Jd = (self._Dpa_m @ Jm.reshape(len(Jm), -1)).reshape(len(d), 3, n)
                J = np.vstack([J, pt.sqrt_w * np.einsum("ik,ikn->in", u, Jd)])
        return r, J

    def objective(self, q: np.ndarray, q_ref: np.ndarray) -> float:
        """The objective at q [m^2] for the current targets, regularised toward q_ref."""
        r, _ = self._residuals(self.model.points(q), None)
        dq = q - q_ref
        return float(r @ r + self.regularization * (dq @ dq))

    def _gauss_newton(self, q: np.ndarray, q_ref: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                      iterations: int) -> tuple[np.ndarray, int, float, np.ndarray]:
        """At most ``iterations`` trust-region Gauss-Newton steps from q, inside [lo, hi] [rad].

        Each step is one box QP: [lo, hi] intersected with the trust region |dq| <= radius
        [rad]. A step that does not lower the objective is refused and the radius shrinks
        (targets beyond the hand's reach leave large residuals, where plain Gauss-Newton
        overshoots); a step that does as well as predicted widens it.

        Returns:
            (q, QPs solved, objective at q [m^2], residual at q).
        """
        lam = self.regularization
        reg = self._reg
        radius = self.trust_radius
        tol = self.tolerance
        model, residuals, solve = self.model, self._residuals, self._qp.solve
        r, J = residuals(*model.points_moving_jacobians(q))
        dq = q - q_ref
        f = float(r @ r + lam * (dq @ dq))
        iters = 0
        for _ in range(iterations):
            H = J.T @ J
            H += reg
            g = J.T @ r + lam * dq
            lb = lo - q
            ub = hi - q
            np.maximum(lb, -radius, out=lb)
            np.minimum(ub, radius, out=ub)
            x = solve(H, g, lb, ub)
            iters += 1
            predicted = -float(2.0 * (g @ x) + x @ (H @ x))
            size = float(np.abs(x).max())
            if size < tol or predicted < PREDICTED_TOLERANCE:
                break
            q_new = q + x
            np.maximum(q_new, lo, out=q_new)
            np.minimum(q_new, hi, out=q_new)
            r_new, _ = residuals(model.points(q_new), None)  # the Jacobian only if the step is kept
            dq_new = q_new - q_ref
            f_new = float(r_new @ r_new + lam * (dq_new @ dq_new))
            rho = (f - f_new) / predicted
            if rho < 0.25:
                radius = 0.25 * min(radius, size)
            elif rho > 0.75:
                radius = min(2.0 * radius, self.max_trust_radius)
            if f_new < f:
                q, f, dq, r = q_new, f_new, dq_new, r_new
                if iters < iterations:
                    r, J = residuals(*model.points_moving_jacobians(q))
        return q, iters, f, r

    def _solve(self, h: np.ndarray, dt: float) -> tuple[int, bool, float, bool]:
        self._set_targets(h)
        lo, hi = self.lower, self.upper
        # 1. the ideal joints (position limits only), warm-started from the previous ideal
        ref = self._q_ideal
        q, iters, cost, r = self._gauss_newton(ref, ref, lo, hi, self.iterations)
        restarted = False
        if self.seeds is not None:
            q, it2, cost, restarted = self._restart(q, ref, cost, r)
            iters += it2
        self._q_ideal = q
        # 2. the command, inside the per-frame velocity box around the previous command
        q_prev = self._q
        step = self.model.velocity * dt
        L = np.maximum(lo, q_prev - step)
        U = np.minimum(hi, q_prev + step)
        q_cmd = np.minimum(np.maximum(q, L), U)
        limited = bool((q_cmd != q).any())
        if limited:
            q_cmd, it2, _, _ = self._gauss_newton(q_cmd, q_prev, L, U, self.command_iterations)
            iters += it2
        self._q = np.minimum(np.maximum(q_cmd, L), U)
        return iters, limited, cost, restarted

    def _group_costs(self, q: np.ndarray, q_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per group: objective (G,) [m^2] and worst unweighted vector or pinch error (G,) [m] at q."""
        groups = self._groups
        P = self.model.points(q)
        vt, pt = self.vectors, self.pinch
        e = vt.vectors(P) - vt.target
        ev = np.sqrt((e * e).sum(axis=1))
        dq = q - q_ref
        cost = groups.vectors @ (vt.weight * ev * ev) + groups.joints @ (self.regularization * dq * dq)
        worst = (groups.vectors * ev).max(axis=1, initial=0.0)
        if self._pinching:
            d = pt.differences(P)[pt.active]
            ep = np.abs(np.sqrt((d * d).sum(axis=1)) - pt.spec.distance)
            cost += groups.pinch @ (pt.weight * ep * ep)
            worst = np.maximum(worst, (groups.pinch * ep).max(axis=1, initial=0.0))
        return cost, worst

    def _restart(self, q: np.ndarray, ref: np.ndarray, cost: float, r: np.ndarray) -> tuple[np.ndarray, int, float, bool]:
        """A second run from the seed table for the groups left poor (see :class:`SeedTable`)."""
        groups, vt = self._groups, self.vectors
        k = vt.k
        rv = r[:3 * k].reshape(k, 3)
        e2 = (rv * rv).sum(axis=1)  # w_i |e_i|^2
        track = groups.vectors @ e2
        worst = np.sqrt((groups.vectors * e2 / np.maximum(vt.weight, 1e-300)).max(axis=1, initial=0.0))
        if self._pinching:
            rp = r[3 * k:]
            track = track + groups.pinch @ (rp * rp)
            worst = np.maximum(worst, (groups.pinch * np.abs(rp) / self.pinch.sqrt_w).max(axis=1, initial=0.0))
        poor = worst > self.restart_above
        if not poor.any():
            return q, 0, cost, False
        table = self.seeds.costs(groups, vt, self.pinch)  # (S, G)
        best = np.argmin(table, axis=0)
        candidates = poor & (table[best, np.arange(groups.count)] < 0.5 * track)
        if not candidates.any():
            return q, 0, cost, False
        seed = q.copy()
        for g in np.flatnonzero(candidates):
            mask = groups.joints[g]
            seed[mask] = self.seeds.q[best[g], mask]
        q2, iters, _, _ = self._gauss_newton(seed, ref, self.lower, self.upper, self.iterations)
        gcost, _ = self._group_costs(q, ref)
        gcost2, _ = self._group_costs(q2, ref)
        better = candidates & (gcost2 < gcost)
        if not better.any():
            return q, iters, cost, False
        self.restarts += 1
        q = np.where(groups.joints[better].any(axis=0), q2, q)
        return q, iters, float(np.where(better, gcost2, gcost).sum()), True

    # ------------------------------------------------------------------ offline
    def retarget_sequence(self, landmarks: np.ndarray, *, frame: str | None = None, dt: float | None = None,
                          reset: bool = True) -> np.ndarray:
        """(N, 21, 3) landmarks -> (N, n) joints [rad], frame by frame as in real time.

        Args:
            landmarks: A sequence of detections in ``frame`` (NaN frames count as bad input).
            frame: "world" or "wrist" (default the hand file's input.frame).
            dt: Time between detections [s] (default 1 / input.rate).
            reset: Start from home (True) or from the current state.
        """
        seq = np.asarray(landmarks, dtype=float)
        if seq.ndim != 3 or seq.shape[1:] != (21, 3):
            raise LandmarkError(f"landmarks: shape {seq.shape}, allowed: (N, 21, 3)")
        if reset:
            self.reset()
        out = np.empty((len(seq), self.n))
        for i, p in enumerate(seq):
            out[i] = self.step(p, dt=dt, frame=frame).q
        return out
