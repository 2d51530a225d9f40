"""The IK tick's QP assembly and integration, compiled (numba).

:class:`teledex_rt.ik.DiffIK` defines its QP through small Task and Limit
objects (the definitions, ``DiffIK.tasks`` and ``DiffIK.limits``;
:meth:`DiffIK.problem` builds the QP from them and the tests check that against
finite differences and a qpsolvers reference). In the control path the frame
task, the posture task and the built-in limits come from :func:`assemble`: one
compiled call instead of some forty small numpy calls (which were most of the
step in Python); any other task or box limit in those tuples is added by its own
methods after it. Each task owns the terms the kernel reads of it (``FrameTask.terms``,
``PostureTask.terms``, in the layouts below), kept current by its setters. The tests compare the two on random and
adversarial configurations, with and without such additions.

Pinocchio (kinematics, ``log3``, ``Jlog3``) and proxsuite (the solve) stay the libraries'
own calls; only the arithmetic between them is here.
"""

from __future__ import annotations

import logging
import math

import numba
import numpy as np
from numba import types

log = logging.getLogger(__name__)

BIG = 1e20  #: "no bound" for proxsuite, which wants finite bounds

# ---- the layouts: one definition, read by the packing below (Python) and the kernels (compiled)
#
# The frame task's terms (FrameTask.terms, float64 (FRAME_SIZE,)): target position [m] (3),
# feedforward twist [m/s, rad/s] (6), weights (6), gain [1/s] (1).
# Each field ends where the next begins (frame_views).
FRAME_TARGET, FRAME_FEEDFORWARD, FRAME_WEIGHT, FRAME_GAIN, FRAME_SIZE = 0, 3, 9, 15, 16


def frame_views(terms: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The frame task's terms (FRAME_SIZE,) as views: target (3,), feedforward (6,), weights (6,), gain (1,)."""
    return (terms[FRAME_TARGET:FRAME_FEEDFORWARD], terms[FRAME_FEEDFORWARD:FRAME_WEIGHT],
            terms[FRAME_WEIGHT:FRAME_GAIN], terms[FRAME_GAIN:FRAME_SIZE])


def posture_layout(n: int) -> tuple[int, int, int, int]:
    """The posture task's terms (PostureTask.terms, float64): home [rad] (n), weights (n), gain [1/s] (1).
    Returns the offsets of home, weight, gain and the size."""
    return 0, n, 2 * n, 2 * n + 1


# The robot's constants (pack_constants, read-only): 1 / dt [1/s], the damping weight, the braking
# step hold_step [s] (dt * hold deceleration share), the Cartesian braking deceleration [m/s^2], then
# the limits (5, n) rows upper, lower [rad], acceleration [rad/s^2], velocity [rad/s], acceleration * dt
# [rad/s], then the walls (3 + k + 3, 4) rows [s | c] (see assemble).
CONST_INV_DT, CONST_DAMPING, CONST_HOLD_STEP, CONST_BRAKE, CONST_LIMITS = 0, 1, 2, 3, 4


def output_layout(n: int, rows: int) -> tuple[int, int, int, int, int]:
    """assemble's output buffer: H (n, n), g (n,), C (rows, n), lu (2, rows), each C-contiguous (what
    proxsuite takes without a copy). Returns the offsets of H, g, C, lu and the size."""
    g0 = n * n
    c0 = g0 + n
    lu0 = c0 + rows * n
    return 0, g0, c0, lu0, lu0 + 2 * rows


def _compiled(signature=None):
    """numba.njit (with the signature, if given), cached on disk (beside the module or in the user's
    cache) where numba finds a writable place; else compiled at each start (about a second at import)."""
    def wrap(fn):
        opts = dict(cache=True, nogil=True)
        try:
            return numba.njit(signature, **opts)(fn) if signature is not None else numba.njit(**opts)(fn)
        except RuntimeError as exc:  # "no locator available": a read-only install without a home
            log.info("numba cannot cache %s (%s): compiling at each start", fn.__name__, exc)
            opts["cache"] = False
            return numba.njit(signature, **opts)(fn) if signature is not None else numba.njit(**opts)(fn)
    return wrap


_posture_layout = _compiled()(posture_layout)  # the same layouts inside the compiled kernels
_output_layout = _compiled()(output_layout)


def pack_constants(dt: float, upper, lower, acceleration, velocity, walls, damping: float, hold_step: float,
                   brake: float) -> np.ndarray:
    """The per-robot constants of :func:`assemble` and :func:`integrate`, one read-only vector (layout
    above: ``CONST_*``)."""
    lim = np.vstack([upper, lower, acceleration, velocity, np.asarray(acceleration) * dt])
    head = np.zeros(CONST_LIMITS)
    head[CONST_INV_DT], head[CONST_DAMPING], head[CONST_HOLD_STEP], head[CONST_BRAKE] = 1.0 / dt, damping, hold_step, brake
    out = np.concatenate([head, lim.ravel(), np.asarray(walls, dtype=float).ravel()])
    out.flags.writeable = False
    return out


def pack_outputs(n: int, rows: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One buffer for :func:`assemble`'s output and its views H (n, n), g (n,), C (rows, n), lu (2, rows)."""
    h0, g0, c0, lu0, size = output_layout(n, rows)
    buf = np.zeros(size)
    return buf, buf[h0:g0].reshape(n, n), buf[g0:c0], buf[c0:lu0].reshape(rows, n), buf[lu0:].reshape(2, rows)


# Explicit signatures: compiled once at import (or loaded from numba's cache), never in the control
# loop. Inputs are read-only views of any layout (a writable or contiguous array converts); outputs
# are the solver buffers, C-contiguous. Passing an argument has a cost (tens of ns each, measured by
# the arm bench's IK step), so the terms of each task and the robot's constants travel as one vector
# each, in the layouts above.
_f8 = types.float64
_IN1, _IN2 = types.Array(_f8, 1, "A", readonly=True), types.Array(_f8, 2, "A", readonly=True)
_TERMS = types.Array(_f8, 1, "C", readonly=True)
_OUT1 = types.Array(_f8, 1, "C")
#                         J     p     rot_err jlog  q     dq    dv_lo dv_hi tracking       frame   posture const   out
_ASSEMBLE = types.void(_IN2, _IN1, _IN1, _IN2, _IN1, _IN1, _IN1, _IN1, types.boolean, _TERMS, _TERMS, _TERMS, _OUT1)
_INTEGRATE = types.boolean(_IN1, _IN1, _IN1, _IN1, _f8, _TERMS, _OUT1, _OUT1)
_ACTIVE = types.Array(types.int8, 1, "C")
_CERTIFIED = types.int64(_OUT1, _ACTIVE, _OUT1, _OUT1)
_POLISH = types.boolean(_OUT1, _IN1, _ACTIVE, _OUT1, _OUT1)

#: certified_minimum's answers: how the QP was solved, or NONE (the QP solver decides)
CERT_NONE, CERT_FREE, CERT_LAST_SET, CERT_SUBSET = -1, 0, 1, 2
#: certified_minimum tries the subsets of at most this many candidate rows (else the QP solver decides)
GUESS_ROWS = 4
#: polish: a row of the solver's answer within this of a bound [the row's units: m/s, rad/s; relative
#: to 1 + |bound|] is taken as held there (proxsuite's answers can stand 5e-5 off a binding row)
POLISH_TOL = 1e-4


@_compiled(_ASSEMBLE)
def assemble(J, p, rot_err, jlog, q, dq, dv_lo, dv_hi, tracking, frame, posture, const, out):  # pragma: no cover - compiled (its Python source is tested through numba)
    """Fill the QP ``min 1/2 x^T H x + g^T x, l <= C x <= u`` of one tick.

    Args:
        J: (6, n) EE Jacobian, base frame [m/rad, rad/rad]. p: (3,) EE position [m].
        rot_err: (3,) e = log3(E), E = R_target R^T [rad]. jlog: (3, 3) Jlog3(E), the derivative of
            log3 under a right perturbation: d e = -jlog w dt for an EE angular velocity w (base
            frame), d e = jlog^T w_t dt for the target's w_t. The frame task's angular rows are
            these error coordinates: jlog J_w dq toward gain e + jlog^T w_ff.
        q, dq: (n,) state [rad, rad/s].
        dv_lo, dv_hi: (n,) bounds on the velocity change this tick [rad/s]: -/+ acceleration * dt,
            narrowed by the jerk limit around the previous tick's acceleration where there is one.
        tracking: False: H = I, g = 0 and the gentler box of the braking step (brake to rest).
        frame: the frame task's terms (``FRAME_*``: target [m], feedforward [m/s, rad/s], weights, gain).
        posture: the posture task's terms (:func:`posture_layout`: home [rad], weights, gain [1/s]).
        const: :func:`pack_constants` (``CONST_*``): 1 / dt, the damping weight of || dq ||^2, the
            braking step, the Cartesian braking deceleration, the joint limits, and the walls ws,
            (6 + k, 4) rows [s | c]: distances to the walls d = s . p + c [m], in the order max faces,
            k half-spaces (s = -unit normal), min faces.
        out: :func:`pack_outputs` buffer of H (n, n), g (n,), C (3 + k + n, n), lu (2, 3 + k + n)
            rows l, u: the workspace rows first (C's first 3 + k rows are written), then the
            joint box on dq (lu's last n columns; C's last n rows, the identity, are left as
            they are).

    Where a joint's box comes out empty (the state left the feasible set: started outside
    the limits, or a real robot lagging) the acceleration limit wins and the joint heads
    back as fast as allowed.
    """
    n = q.shape[0]
    inv_dt, damping, hold_step, brake = const[CONST_INV_DT], const[CONST_DAMPING], const[CONST_HOLD_STEP], const[CONST_BRAKE]
    lim = const[CONST_LIMITS:CONST_LIMITS + 5 * n].reshape((5, n))
    upper, lower, acc, vel = lim[0], lim[1], lim[2], lim[3]
    ws = const[CONST_LIMITS + 5 * n:].reshape((-1, 4))
    m = ws.shape[0] - 3  # workspace rows: 3 box axes + k half-spaces
    rows = m + n
    h0, g0, c0, lu0, size = _output_layout(n, rows)
    H = out[h0:g0].reshape((n, n))
    g = out[g0:c0]
    C = out[c0:lu0].reshape((rows, n))
    lu = out[lu0:size].reshape((2, rows))
    l, u = lu[0], lu[1]
    ph, pw, pg, _ = _posture_layout(n)
    home, wp, posture_gain = posture[ph:pw], posture[pw:pg], posture[pg]
    target_p, ff = frame[FRAME_TARGET:FRAME_FEEDFORWARD], frame[FRAME_FEEDFORWARD:FRAME_WEIGHT]  # (frame_views)
    w6, gain = frame[FRAME_WEIGHT:FRAME_GAIN], frame[FRAME_GAIN]
    # ---- cost: frame task (J_t^T W J_t, -J_t^T W e), posture (W, W gain (q - home)), damping I.
    # The frame task's Jacobian J_t is J with the angular rows in log coordinates, jlog J_w: its
    # angular products are J_w^T M J_w with M = jlog^T W_w jlog, and -J_w^T v with v = jlog^T W_w e_w.
    if tracking:
        e0 = gain * (target_p[0] - p[0]) + ff[0]
        e1 = gain * (target_p[1] - p[1]) + ff[1]
        e2 = gain * (target_p[2] - p[2]) + ff[2]
        e3 = gain * rot_err[0] + jlog[0, 0] * ff[3] + jlog[1, 0] * ff[4] + jlog[2, 0] * ff[5]
        e4 = gain * rot_err[1] + jlog[0, 1] * ff[3] + jlog[1, 1] * ff[4] + jlog[2, 1] * ff[5]
        e5 = gain * rot_err[2] + jlog[0, 2] * ff[3] + jlog[1, 2] * ff[4] + jlog[2, 2] * ff[5]
        we3, we4, we5 = w6[3] * e3, w6[4] * e4, w6[5] * e5
        v0 = jlog[0, 0] * we3 + jlog[1, 0] * we4 + jlog[2, 0] * we5
        v1 = jlog[0, 1] * we3 + jlog[1, 1] * we4 + jlog[2, 1] * we5
        v2 = jlog[0, 2] * we3 + jlog[1, 2] * we4 + jlog[2, 2] * we5
        M = np.empty((3, 3))
        for a in range(3):
            for b in range(3):
                M[a, b] = (jlog[0, a] * w6[3] * jlog[0, b] + jlog[1, a] * w6[4] * jlog[1, b]
                           + jlog[2, a] * w6[5] * jlog[2, b])
        for i in range(n):
            a0 = w6[0] * J[0, i]
            a1 = w6[1] * J[1, i]
            a2 = w6[2] * J[2, i]
            a3 = M[0, 0] * J[3, i] + M[0, 1] * J[4, i] + M[0, 2] * J[5, i]
            a4 = M[1, 0] * J[3, i] + M[1, 1] * J[4, i] + M[1, 2] * J[5, i]
            a5 = M[2, 0] * J[3, i] + M[2, 1] * J[4, i] + M[2, 2] * J[5, i]
            g[i] = wp[i] * posture_gain * (q[i] - home[i]) - (a0 * e0 + a1 * e1 + a2 * e2
                                                              + J[3, i] * v0 + J[4, i] * v1 + J[5, i] * v2)
            for j in range(i, n):
                h = a0 * J[0, j] + a1 * J[1, j] + a2 * J[2, j] + a3 * J[3, j] + a4 * J[4, j] + a5 * J[5, j]
                H[i, j] = h
                H[j, i] = h
            H[i, i] += damping + wp[i]
    else:
        for i in range(n):
            g[i] = 0.0
            for j in range(n):
                H[i, j] = 1.0 if i == j else 0.0
    # ---- joint box: position limits with braking, velocity, acceleration
    for i in range(n):
        d_up = max(upper[i] - q[i], 0.0)
        d_dn = max(q[i] - lower[i], 0.0)
        w_up = min(math.sqrt(acc[i] * d_up), d_up * inv_dt, vel[i])
        w_dn = min(math.sqrt(acc[i] * d_dn), d_dn * inv_dt, vel[i])
        a_up = dq[i] + dv_hi[i]
        a_dn = -dq[i] - dv_lo[i]
        hi = min(w_up, a_up)
        lo = -min(w_dn, a_dn)
        if lo > hi:
            x = min(max(0.0, -w_dn), max(-w_dn, w_up))
            x = min(max(x, -a_dn), a_up)
            lo = x
            hi = x
        if not tracking:  # brake: the box of a gentler deceleration (hold_step: dt * its share of acc)
            d = acc[i] * hold_step
            lo = min(max(lo, dq[i] - d), hi)
            hi = max(min(hi, dq[i] + d), lo)
        l[m + i] = lo
        u[m + i] = hi
    # ---- workspace: box faces and half-spaces on p + Jp dq dt, braking-rate bounds
    k = m - 3
    two_brake = 2.0 * brake
    for r in range(m + 3):
        d = max(ws[r, 0] * p[0] + ws[r, 1] * p[1] + ws[r, 2] * p[2] + ws[r, 3], 0.0)
        rate = min(math.sqrt(d * two_brake), d * inv_dt)
        if r < 3 + k:
            u[r] = rate
        else:
            l[r - 3 - k] = -rate
    for r in range(3):
        for j in range(n):
            C[r, j] = J[r, j]
    for h in range(k):
        l[3 + h] = -BIG
        for j in range(n):
            C[3 + h, j] = -(ws[3 + h, 0] * J[0, j] + ws[3 + h, 1] * J[1, j] + ws[3 + h, 2] * J[2, j])


@_compiled(_INTEGRATE)
def integrate(x, lb, ub, q, dt, const, q_out, dq_out):  # pragma: no cover - compiled
    """x clipped to [lb, ub], q_out = q + x dt within the position limits of ``const``
    (:func:`pack_constants`), dq_out = (q_out - q) / dt.

    Returns False when x has a non-finite entry (then nothing is written).
    """
    n = q.shape[0]
    inv_dt, lim = const[CONST_INV_DT], const[CONST_LIMITS:CONST_LIMITS + 5 * n].reshape((5, n))
    upper, lower = lim[0], lim[1]
    for i in range(n):
        if not math.isfinite(x[i]):
            return False
    for i in range(n):
        v = min(max(x[i], lb[i]), ub[i])
        qn = min(max(q[i] + v * dt, lower[i]), upper[i])
        q_out[i] = qn
        dq_out[i] = (qn - q[i]) * inv_dt
    return True


@_compiled()
def _row(C, r, x):  # pragma: no cover - compiled
    """Row r of C times x."""
    c = 0.0
    for j in range(x.shape[0]):
        c += C[r, j] * x[j]
    return c


@_compiled()
def _on_active_set(out, active, x, z, n, rows):  # pragma: no cover - compiled
    """The KKT point of the QP with the rows of ``active`` held at their bound (+1 upper, -1 lower) as
    equalities; True (written to x, and the rows' multipliers to z, 0 on the free rows: proxsuite's
    convention) when it is the QP's solution: every multiplier of the right sign
    (>= 0 on an upper bound, <= 0 on a lower one) and every other row satisfied exactly."""
    h0, g0, c0, lu0, size = _output_layout(n, rows)
    H = out[h0:g0].reshape((n, n))
    C = out[c0:lu0].reshape((rows, n))
    lu = out[lu0:size].reshape((2, rows))
    m = 0
    for r in range(rows):
        if active[r] != 0:
            m += 1
    if m > n:  # more equalities than unknowns: no point (a dependent set at best)
        return False
    A = np.zeros((n + m, n + m))
    b = np.empty(n + m)
    A[:n, :n] = H
    for i in range(n):
        b[i] = -out[g0 + i]
    k = n
    for r in range(rows):
        if active[r] != 0:
            for j in range(n):
                A[k, j] = C[r, j]
                A[j, k] = C[r, j]
            b[k] = lu[1, r] if active[r] > 0 else lu[0, r]
            k += 1
    try:
        s = np.linalg.solve(A, b)
    except Exception:  # noqa: BLE001 - a dependent set of rows: never raise in the control path
        return False
    for i in range(n + m):
        if not math.isfinite(s[i]):
            return False
    k = n
    for r in range(rows):
        if active[r] != 0:
            nu = s[k]
            k += 1
            if (active[r] > 0 and not nu >= 0.0) or (active[r] < 0 and not nu <= 0.0):
                return False
        elif not (lu[0, r] <= _row(C, r, s[:n]) <= lu[1, r]):
            return False
    for i in range(n):
        x[i] = s[i]
    k = n
    for r in range(rows):
        if active[r] != 0:
            z[r] = s[k]
            k += 1
        else:
            z[r] = 0.0
    return True


@_compiled(_CERTIFIED)
def certified_minimum(out, active, x, z):  # pragma: no cover - compiled
    """The QP's solution where a certificate of it is cheap: the strictly convex QP (H >= damping > 0)
    has one solution, and a point that meets its KKT conditions is it. Tried in order:

    1. the cost's own minimum, x = -H^-1 g (numpy's solve), if it satisfies every row l <= C x <= u
       exactly (no constraint binds: all multipliers zero; most ticks);
    2. the point with the rows of ``active`` held at their bounds (the rows the last constrained QP
       held: a joint at its limit, the EE on a wall, tick after tick), if its multipliers have the
       right signs (>= 0 on an upper bound, <= 0 on a lower one) and every other row holds exactly;
    3. the same on each subset of the rows the free minimum violates or ``active`` holds, largest
       first, where there are at most GUESS_ROWS of them (at most 2^GUESS_ROWS - 1 solves of a few
       unknowns each; a row that binds is nearly always one of these).

    Args:
        out: :func:`pack_outputs` buffer of H, g, C, lu, as :func:`assemble` (and any task or limit
            added after it) left it. active: int8 (rows,), +1 / -1 a row held at its upper / lower
            bound, 0 free: the guess of 2, replaced by the set of 3 when one of those holds.
            x: (n,) written with the solution when there is one; z: (rows,) with its multipliers
            (proxsuite's convention: > 0 on an upper bound, < 0 on a lower one; a warm start for it).

    Returns CERT_FREE, CERT_LAST_SET, CERT_SUBSET, or CERT_NONE (x untouched): then the QP solver
    decides (and :func:`polish` makes its answer exact). A wrong guess is never taken: it only costs
    its solve (a linear system of n + m unknowns).
    """
    n = x.shape[0]
    rows = (out.shape[0] - n * n - n) // (n + 2)
    h0, g0, c0, lu0, size = _output_layout(n, rows)
    H = out[h0:g0].reshape((n, n))
    C = out[c0:lu0].reshape((rows, n))
    lu = out[lu0:size].reshape((2, rows))
    try:
        xs = np.linalg.solve(H, -out[g0:c0])
    except Exception:  # noqa: BLE001 - singular to machine precision: never raise in the control path
        return CERT_NONE
    for i in range(n):
        if not math.isfinite(xs[i]):
            return CERT_NONE
    sign = np.zeros(rows, np.int8)  # the rows violated (their side), else the ones active holds
    feasible = True
    for r in range(rows):
        c = _row(C, r, xs)
        if not c <= lu[1, r]:  # (negated: a NaN bound counts as violated, never as satisfied)
            sign[r] = 1
            feasible = False
        elif not c >= lu[0, r]:
            sign[r] = -1
            feasible = False
    if feasible:
        x[:] = xs
        z[:] = 0.0
        return CERT_FREE
    held = False
    for r in range(rows):
        if active[r] != 0:
            held = True
    if held and _on_active_set(out, active, x, z, n, rows):
        return CERT_LAST_SET
    cand = np.empty(GUESS_ROWS, np.int64)
    m = 0
    for r in range(rows):
        if sign[r] == 0:
            sign[r] = active[r]
        if sign[r] != 0:
            if m == GUESS_ROWS:
                return CERT_NONE
            cand[m] = r
            m += 1
    guess = np.empty(rows, np.int8)
    for size_ in range(m, 0, -1):
        for mask in range(1, 1 << m):
            bits = 0
            for i in range(m):
                bits += (mask >> i) & 1
            if bits != size_:
                continue
            guess[:] = 0
            for i in range(m):
                if (mask >> i) & 1:
                    guess[cand[i]] = sign[cand[i]]
            same = True
            for r in range(rows):
                if guess[r] != active[r]:
                    same = False
            if not same and _on_active_set(out, guess, x, z, n, rows):
                active[:] = guess
                return CERT_SUBSET
    return CERT_NONE


@_compiled(_POLISH)
def polish(out, x0, active, x, z):  # pragma: no cover - compiled
    """An iterative solver's answer x0 made exact where its binding rows can be told: ``active`` (int8,
    rows) := the rows x0 holds at a bound within POLISH_TOL (+1 upper, -1 lower, 0 free), and x := the
    KKT point on them if it is the QP's solution, z := its multipliers (as in :func:`certified_minimum`;
    OSQP's "polish" step is the same idea). Returns whether it is; ``active`` is the next QP's first
    guess either way."""
    n = x.shape[0]
    rows = active.shape[0]
    h0, g0, c0, lu0, size = _output_layout(n, rows)
    C = out[c0:lu0].reshape((rows, n))
    lu = out[lu0:size].reshape((2, rows))
    for r in range(rows):
        c = _row(C, r, x0)
        if c >= lu[1, r] - POLISH_TOL * (1.0 + abs(lu[1, r])):
            active[r] = 1
        elif c <= lu[0, r] + POLISH_TOL * (1.0 + abs(lu[0, r])):
            active[r] = -1
        else:
            active[r] = 0
    return _on_active_set(out, active, x, z, n, rows)
