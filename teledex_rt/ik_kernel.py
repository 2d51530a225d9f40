"""The IK tick's QP assembly and integration, compiled (numba).

:class:`teledex_rt.ik.DiffIK` defines its QP through small Task and Limit
objects (the definitions; :meth:`DiffIK.problem` builds the QP from them and
the tests check that against finite differences and a qpsolvers reference).
In the control path the same numbers come from :func:`assemble`: one compiled
call instead of some forty small numpy calls (~0.5 us each in Python, which
was most of the step). The tests compare the two on random and adversarial
configurations.

Pinocchio (kinematics, ``log3``) and proxsuite (the solve) stay the libraries'
own calls; only the arithmetic between them is here.
"""

from __future__ import annotations

import logging
import math

import numba
from numba import types

log = logging.getLogger(__name__)

BIG = 1e20  #: "no bound" for proxsuite, which wants finite bounds

# Explicit signatures: compiled once at import (or loaded from numba's cache), never in the
# control loop. Inputs are read-only views of any layout (a writable or contiguous array
# converts); outputs are the solver buffers, C-contiguous.
_f8 = types.float64
_IN1, _IN2 = types.Array(_f8, 1, "A", readonly=True), types.Array(_f8, 2, "A", readonly=True)
_OUT1, _OUT2 = types.Array(_f8, 1, "C"), types.Array(_f8, 2, "C")
_ASSEMBLE = types.void(_IN2, _IN1, _IN1, _IN1, _IN1, _f8, _IN1, _IN1, types.boolean,
                        _IN1, _IN1, _f8, _IN1, _f8, _IN2, _f8, _f8, _IN2, _f8,
                        _OUT2, _OUT1, _OUT2, _OUT2, _OUT2)
_INTEGRATE = types.boolean(_IN1, _IN1, _IN1, _IN1, _f8, _f8, _IN1, _IN1, _OUT1, _OUT1)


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
def assemble(J, p, rot_err, target_p, feedforward, gain, q, dq, tracking,
             w6, wp, posture_gain, home, damping, lim, inv_dt, hold_step, ws, brake,
             H, g, C, lu, box):  # pragma: no cover - compiled (its Python source is tested through numba)
    """Fill the QP ``min 1/2 x^T H x + g^T x, l <= C x <= u, lb <= x <= ub`` of one tick.

    Args:
        J: (6, n) EE Jacobian, base frame [m/rad, rad/rad]. p: (3,) EE position [m].
        rot_err: (3,) log3(R_target R^T) [rad]. target_p: (3,) [m]. feedforward: (6,) [m/s, rad/s].
        gain: Frame-task feedback gain [1/s]. q, dq: (n,) state [rad, rad/s].
        tracking: False: H = I, g = 0 and the gentler box of ``hold_step`` (brake to rest).
        w6: (6,) frame-task weights. wp: (n,) posture weights. posture_gain: [1/s].
        home: (n,) posture target [rad]. damping: weight of || dq ||^2.
        lim: (5, n) joint limits, rows upper, lower [rad], acceleration [rad/s^2], velocity
            [rad/s], acceleration * dt [rad/s] (one argument: each costs ~75 ns to pass).
        inv_dt: 1 / dt [1/s]. hold_step: dt * the braking deceleration's share of acc (the
            velocity change per tick when braking is hold_step * acc [rad/s]).
        ws: (6 + k, 4) rows [s | c]: distances to the walls d = s . p + c [m], in the order
            max faces, k half-spaces (s = -unit normal), min faces.
        brake: Cartesian braking deceleration [m/s^2].
        H, g, C, lu, box: Output buffers (n, n), (n,), (3 + k, n), (2, 3 + k) rows l, u,
            (2, n) rows lb, ub.

    Where a joint's box comes out empty (the state left the feasible set: started outside
    the limits, or a real robot lagging) the acceleration limit wins and the joint heads
    back as fast as allowed.
    """
    n = q.shape[0]
    upper, lower, acc, vel, adt = lim[0], lim[1], lim[2], lim[3], lim[4]
    l, u, lb, ub = lu[0], lu[1], box[0], box[1]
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
        a_up = dq[i] + adt[i]
        a_dn = -dq[i] + adt[i]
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
        lb[i] = lo
        ub[i] = hi
    # ---- workspace: box faces and half-spaces on p + Jp dq dt, braking-rate bounds
    m = ws.shape[0]
    k = m - 6
    two_brake = 2.0 * brake
    for r in range(m):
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
def integrate(x, lb, ub, q, dt, inv_dt, lower, upper, q_out, dq_out):  # pragma: no cover - compiled
    """x clipped to its box, q_out = q + x dt within [lower, upper], dq_out = (q_out - q) / dt.

    Returns False when x has a non-finite entry (then nothing is written).
    """
    n = q.shape[0]
    for i in range(n):
        if not math.isfinite(x[i]):
            return False
    for i in range(n):
        v = min(max(x[i], lb[i]), ub[i])
        qn = min(max(q[i] + v * dt, lower[i]), upper[i])
        q_out[i] = qn
        dq_out[i] = (qn - q[i]) * inv_dt
    return True
