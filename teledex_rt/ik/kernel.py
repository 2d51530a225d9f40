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
FRAME_TARGET, FRAME_FEEDFORWARD, FRAME_WEIGHT, FRAME_GAIN, FRAME_SIZE = 0, 3, 9, 15, 16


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
_FREE = types.boolean(_OUT1, _OUT1)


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
    target_p, ff = frame[FRAME_TARGET:FRAME_TARGET + 3], frame[FRAME_FEEDFORWARD:FRAME_FEEDFORWARD + 6]
    w6, gain = frame[FRAME_WEIGHT:FRAME_WEIGHT + 6], frame[FRAME_GAIN]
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


@_compiled(_FREE)
def free_minimum(out, x):  # pragma: no cover - compiled
    """The QP's solution when no constraint binds: the minimum of its cost alone, x = -H^-1 g (numpy's
    solve), if it satisfies every row l <= C x <= u exactly. A strictly convex QP (H >= damping > 0)
    whose unconstrained minimum is feasible has that minimum as its solution (the KKT conditions
    with all multipliers zero), so no iteration is needed.

    Args:
        out: :func:`pack_outputs` buffer of H, g, C, lu, as :func:`assemble` (and any task or limit
            added after it) left it. x: (n,) written with the solution when there is one.

    Returns False (x untouched) when a row would be violated, H is singular or the solve is not
    finite: the QP solver decides.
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
        return False
    for i in range(n):
        if not math.isfinite(xs[i]):
            return False
    for r in range(rows):
        c = 0.0
        for j in range(n):
            c += C[r, j] * xs[j]
        if not (lu[0, r] <= c <= lu[1, r]):
            return False
    x[:] = xs
    return True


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
