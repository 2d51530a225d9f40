"""The IK tick's QP assembly and integration, compiled (numba).

:class:`teledex_rt.ik.DiffIK` defines its QP through small Task and Limit
objects (the definitions, ``DiffIK.tasks`` and ``DiffIK.limits``;
:meth:`DiffIK.problem` builds the QP from them and the tests check that against
finite differences and a qpsolvers reference). In the control path the frame
task, the posture task and the built-in limits come from :func:`assemble`: one
compiled call instead of some forty small numpy calls (~0.5 us each in Python,
which was most of the step); any other task or box limit in those tuples is
added by its own methods after it. The tests compare the two on random and
adversarial configurations, with and without such additions.

Pinocchio (kinematics, ``log3``) and proxsuite (the solve) stay the libraries'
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

# Explicit signatures: compiled once at import (or loaded from numba's cache), never in the
# control loop. Inputs are read-only views of any layout (a writable or contiguous array
# converts); outputs are the solver buffers, C-contiguous. Each argument costs ~70 ns to pass,
# so the constants travel packed in one vector and the outputs in one buffer (see pack_*).
_f8 = types.float64
_IN1, _IN2 = types.Array(_f8, 1, "A", readonly=True), types.Array(_f8, 2, "A", readonly=True)
_CONST = types.Array(_f8, 1, "C", readonly=True)
_OUT1 = types.Array(_f8, 1, "C")
_ASSEMBLE = types.void(_IN2, _IN1, _IN1, _IN1, _IN1, _f8, _IN1, _IN1, _IN1, _IN1, types.boolean,
                        _IN1, _IN1, _f8, _IN1, _f8, _f8, _f8, _CONST, _OUT1)
_INTEGRATE = types.boolean(_IN1, _IN1, _IN1, _IN1, _f8, _CONST, _OUT1, _OUT1)


def pack_constants(dt: float, upper, lower, acceleration, velocity, walls) -> np.ndarray:
    """The per-robot constants of :func:`assemble` and :func:`integrate`, one read-only vector.

    Layout: [1 / dt [1/s], limits (5, n) rows upper, lower [rad], acceleration [rad/s^2],
    velocity [rad/s], acceleration * dt [rad/s], walls (6 + k, 4) rows [s | c] (see assemble)].
    """
    lim = np.vstack([upper, lower, acceleration, velocity, np.asarray(acceleration) * dt])
    out = np.concatenate([[1.0 / dt], lim.ravel(), np.asarray(walls, dtype=float).ravel()])
    out.flags.writeable = False
    return out


def pack_outputs(n: int, rows: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One buffer for :func:`assemble`'s output and its views H (n, n), g (n,), C (rows, n),
    lu (2, rows), each C-contiguous (what proxsuite takes without a copy)."""
    sizes = (n * n, n, rows * n, 2 * rows)
    buf = np.zeros(sum(sizes))
    H, g, C, lu = np.split(buf, np.cumsum(sizes)[:-1])
    return buf, H.reshape(n, n), g, C.reshape(rows, n), lu.reshape(2, rows)


def _compiled(signature):
    """numba.njit with the signature, cached on disk (beside the module or in the user's cache)
    where numba finds a writable place; else compiled at each start (~1 s at import)."""
    def wrap(fn):
        try:
            return numba.njit(signature, cache=True, nogil=True)(fn)
        except RuntimeError as exc:  # "no locator available": a read-only install without a home
            log.info("numba cannot cache %s (%s): compiling at each start", fn.__name__, exc)
            return numba.njit(signature, nogil=True)(fn)
    return wrap


@_compiled(_ASSEMBLE)
def assemble(J, p, rot_err, target_p, feedforward, gain, q, dq, dv_lo, dv_hi, tracking,
             w6, wp, posture_gain, home, damping, hold_step, brake, const, out):  # pragma: no cover - compiled (its Python source is tested through numba)
    """Fill the QP ``min 1/2 x^T H x + g^T x, l <= C x <= u`` of one tick.

    Args:
        J: (6, n) EE Jacobian, base frame [m/rad, rad/rad]. p: (3,) EE position [m].
        rot_err: (3,) log3(R_target R^T) [rad]. target_p: (3,) [m]. feedforward: (6,) [m/s, rad/s].
        gain: Frame-task feedback gain [1/s]. q, dq: (n,) state [rad, rad/s].
        dv_lo, dv_hi: (n,) bounds on the velocity change this tick [rad/s]: -/+ acceleration * dt,
            narrowed by the jerk limit around the previous tick's acceleration where there is one.
        tracking: False: H = I, g = 0 and the gentler box of ``hold_step`` (brake to rest).
        w6: (6,) frame-task weights. wp: (n,) posture weights. posture_gain: [1/s].
        home: (n,) posture target [rad]. damping: weight of || dq ||^2.
        hold_step: dt * the braking deceleration's share of acc (the velocity change per tick
            when braking is hold_step * acc [rad/s]).
        brake: Cartesian braking deceleration [m/s^2].
        const: :func:`pack_constants`: 1 / dt, the joint limits, and the walls ws, (6 + k, 4)
            rows [s | c]: distances to the walls d = s . p + c [m], in the order max faces,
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
    inv_dt, lim = const[0], const[1:1 + 5 * n].reshape((5, n))
    upper, lower, acc, vel = lim[0], lim[1], lim[2], lim[3]
    ws = const[1 + 5 * n:].reshape((-1, 4))
    m = ws.shape[0] - 3  # workspace rows: 3 box axes + k half-spaces
    rows = m + n
    H = out[:n * n].reshape((n, n))
    g = out[n * n:n * n + n]
    C = out[n * n + n:n * n + n + rows * n].reshape((rows, n))
    lu = out[n * n + n + rows * n:].reshape((2, rows))
    l, u = lu[0], lu[1]
    # ---- cost: frame task (J^T W J, -J^T W e), posture (W, W gain (q - home)), damping I
    if tracking:
        e0 = gain * (target_p[0] - p[0]) + feedforward[0]
        e1 = gain * (target_p[1] - p[1]) + feedforward[1]
        e2 = gain * (target_p[2] - p[2]) + feedforward[2]
        e3 = gain * rot_err[0] + feedforward[3]
        e4 = gain * rot_err[1] + feedforward[4]
        e5 = gain * rot_err[2] + feedforward[5]
        for i in range(n):
            a0 = w6[0] * J[0, i]
            a1 = w6[1] * J[1, i]
            a2 = w6[2] * J[2, i]
            a3 = w6[3] * J[3, i]
            a4 = w6[4] * J[4, i]
            a5 = w6[5] * J[5, i]
            g[i] = wp[i] * posture_gain * (q[i] - home[i]) - (a0 * e0 + a1 * e1 + a2 * e2
                                                              + a3 * e3 + a4 * e4 + a5 * e5)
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
        if not tracking:  # brake: the box of a gentler deceleration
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
    inv_dt, lim = const[0], const[1:1 + 5 * n].reshape((5, n))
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
