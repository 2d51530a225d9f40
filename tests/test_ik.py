"""Kinematics and the IK QP on real Pinocchio models from example-robot-data."""

import numpy as np
import pinocchio as pin
import pytest

from teledex_rt import ConfigError
from teledex_rt.config import ControllerConfig
from teledex_rt.ik import Configuration, DiffIK, IKStatus, KinematicModel
from teledex_rt.trajectory import CartesianTrajectory

ROBOTS = ["xarm7", "panda", "so100"]


@pytest.fixture(scope="module", params=ROBOTS)
def robot(request):
    cfg = ControllerConfig.load(request.param)
    return cfg, KinematicModel(cfg.model, cfg.limits)


def _random_q(model, rng):
    return rng.uniform(model.lower, model.upper)


def test_jacobian_matches_finite_differences(robot):
    cfg, model = robot
    rng = np.random.default_rng(1)
    eps = 1e-6
    for _ in range(10):
        q = _random_q(model, rng)
        k = model.kinematics(q)
        J_fd = np.zeros_like(k.jacobian)
        for i in range(model.n):
            dq = np.zeros(model.n)
            dq[i] = eps
            p1, R1 = model.fk(q + dq)
            p0, R0 = model.fk(q - dq)
            J_fd[:3, i] = (p1 - p0) / (2 * eps)
            J_fd[3:, i] = pin.log3(R1 @ R0.T) / (2 * eps)  # world-frame angular velocity
        np.testing.assert_allclose(k.jacobian, J_fd, atol=1e-6)


def test_frame_task_error_jacobian_is_consistent(robot):
    """The task's error moves at the rate its Jacobian predicts, the orientation rows included, far from
    the target too (d e / d dq = -gain J, the angular rows in log coordinates: Jlog3 J_w); and the
    target's own angular velocity moves the error at the rate its feedforward term says."""
    cfg, model = robot
    ik = DiffIK(model, cfg, 1 / 500)
    rng = np.random.default_rng(2)
    h = 1e-7
    for _ in range(5):
        q = _random_q(model, rng)
        p, R = model.fk(_random_q(model, rng))  # a target far away (angles up to pi)
        ik.frame_task.set_target(p, R)
        c = Configuration(q, np.zeros(model.n), model.kinematics(q))
        e0 = ik.frame_task.compute_error(c)
        J = ik.frame_task.compute_jacobian(c)
        assert np.abs(J[3:] - c.ee.jacobian[3:]).max() > 1e-3  # not the plain Jacobian away from the target
        for i in range(model.n):
            dqi = np.zeros(model.n)
            dqi[i] = h
            c1 = Configuration(q + dqi, np.zeros(model.n), model.kinematics(q + dqi))
            de = (ik.frame_task.compute_error(c1) - e0) / h
            np.testing.assert_allclose(de, -ik.frame_task.gain * J[:, i], atol=1e-4 * ik.frame_task.gain)
        # the target turning at w: the error moves at jlog^T w, the feedforward's angular term
        w = rng.normal(size=3)
        ik.frame_task.set_target(p, pin.exp3(w * h) @ R)
        de = (ik.frame_task.compute_error(c) - e0) / (h * ik.frame_task.gain)  # d log3(E) / dt
        ik.frame_task.set_target(p, R, np.concatenate([np.zeros(3), w]))
        ff = ik.frame_task.compute_error(c) - e0  # the feedforward's share of the error
        np.testing.assert_allclose(de[3:], ff[3:], atol=1e-5)


def test_qp_matches_the_qpsolvers_reference_and_respects_every_limit(robot):
    cfg, model = robot
    dt = 1 / 500
    ik = DiffIK(model, cfg, dt)
    rng = np.random.default_rng(3)
    compared = 0
    for trial in range(25):
        q = _random_q(model, rng)
        while not ik.workspace.contains(model.fk(q)[0]):  # states the pipeline can be in
            q = _random_q(model, rng)
        dq = rng.uniform(-0.1, 0.1, model.n) * model.velocity
        target = model.fk(_random_q(model, rng))
        ik.frame_task.set_target(*target)
        c = ik.configuration(q, dq)
        prob = ik.problem(c)
        res = ik.step(q, dq)
        ref = prob.solve_reference("daqp")
        if ref is None:  # infeasible: ours must have fallen back safely
            assert res.status == IKStatus.FALLBACK
            continue
        if res.status == IKStatus.OK:
            np.testing.assert_allclose(res.dq, np.clip(ref, prob.lb, prob.ub), atol=1e-5)
            compared += 1
        # hard limits
        assert (res.q >= model.lower - 1e-12).all() and (res.q <= model.upper + 1e-12).all()
        assert (np.abs(res.dq) <= model.velocity + 1e-9).all()
        assert (np.abs(res.dq - dq) <= model.acceleration * dt + 1e-9).all()
    assert compared >= 20


@pytest.mark.parametrize("name", ROBOTS)
def test_a_qp_is_solved_exactly_by_its_certificate_or_by_proxsuite(name):
    """Near targets (the usual tick: the hand a little away from the EE): the cost's own minimum, taken
    without proxsuite; far targets held for some ticks (acceleration bounds bind, tick after tick): the
    KKT point of the rows that bind, certified, most without proxsuite. Every certified
    answer equals the daqp reference to rounding and satisfies every row; proxsuite's to its tolerance."""
    cfg = ControllerConfig.load(name)
    model = KinematicModel(cfg.model, cfg.limits)
    dt = 1 / 500
    ik = DiffIK(model, cfg, dt)
    rng = np.random.default_rng(5)
    for reach, ticks, path in ((1e-4, 1, "free_solves"), (0.5, 6, "active_set_solves")):
        before = {k: getattr(ik, k) for k in ("free_solves", "active_set_solves", "solves")}
        for _ in range(12):
            q = np.clip(model.home + rng.uniform(-1e-3, 1e-3, model.n), model.lower, model.upper)
            dq = np.zeros(model.n)
            p, R = model.fk(q)
            ik.frame_task.set_target(p + rng.uniform(-reach, reach, 3), R)
            for _ in range(ticks):
                prob = ik.problem(ik.configuration(q, dq))
                counts = (ik.free_solves, ik.active_set_solves)
                res = ik.step(q, dq)
                ref = prob.solve_reference("daqp")
                assert res.status == IKStatus.OK and ref is not None
                certified = (ik.free_solves, ik.active_set_solves) != counts
                np.testing.assert_allclose(res.dq, np.clip(ref, prob.lb, prob.ub), atol=1e-9 if certified else 1e-5)
                if certified:  # exact: every row holds (to rounding)
                    assert (prob.C @ res.dq <= prob.u + 1e-12).all() and (prob.C @ res.dq >= prob.l - 1e-12).all()
                q, dq = res.q, res.dq
        done = {k: getattr(ik, k) - v for k, v in before.items()}
        if ticks == 1 and name == "so100":  # 5 joints cannot hold the orientation: rows bind even here
            path = "active_set_solves"
        assert done[path] >= (10 if ticks == 1 else 40), (reach, done)
        if ticks > 1:  # proxsuite for a few: the first tick of a target, where the binding rows change
            assert done["active_set_solves"] >= 3 * done["solves"], done


def _random_qp(rng, n, rows):
    """A strictly convex QP in the kernel's buffer: H = A A^T + damping, rows of C random, a box of
    bounds around 0 tight enough that several rows bind (some one-sided)."""
    from teledex_rt.ik import kernel as ik_kernel

    out, H, g, C, lu = ik_kernel.pack_outputs(n, rows)
    A = rng.normal(size=(n, n))
    H[:] = A @ A.T + 1e-3 * np.eye(n)
    g[:] = rng.normal(size=n) * 3
    C[:] = rng.normal(size=(rows, n))
    lu[0] = -rng.uniform(0.05, 1.0, rows)
    lu[1] = rng.uniform(0.05, 1.0, rows)
    lu[0, rng.random(rows) < 0.2] = -ik_kernel.BIG
    return out, H, g, C, lu


def test_the_certificate_never_takes_a_wrong_guess_and_polish_makes_an_answer_exact():
    """Random strictly convex QPs and random guesses of their binding rows: whatever the guess, an
    answer certified_minimum gives is the QP's solution (daqp's, to 1e-8) and satisfies every row;
    each of its three ways is taken on some QPs; polish turns a solution known to 1e-6 into the exact one."""
    from teledex_rt.ik import kernel as ik_kernel
    from teledex_rt.ik.solver import QPProblem

    rng = np.random.default_rng(11)
    ways = {}
    for trial in range(400):
        n = int(rng.integers(2, 8))
        rows = int(rng.integers(1, 2 * n + 1))
        out, H, g, C, lu = _random_qp(rng, n, rows)
        l = np.where(lu[0] <= -ik_kernel.BIG, -np.inf, lu[0])
        ref = QPProblem(H.copy(), g.copy(), C.copy(), l, lu[1].copy(), np.full(n, -np.inf), np.full(n, np.inf)
                        ).solve_reference("daqp")
        if ref is None:
            continue
        Cr = C @ ref
        truth = np.where(Cr >= lu[1] - 1e-9, 1, np.where(Cr <= lu[0] + 1e-9, -1, 0)).astype(np.int8)
        guesses = [truth, np.zeros(rows, np.int8), rng.integers(-1, 2, rows).astype(np.int8),
                   np.where(rng.random(rows) < 0.5, truth, -truth).astype(np.int8)]
        for guess in guesses:
            active, x, z = guess.copy(), np.full(n, np.nan), np.full(rows, np.nan)
            how = ik_kernel.certified_minimum(out, active, x, z)
            ways[how] = ways.get(how, 0) + 1
            if how == ik_kernel.CERT_NONE:
                assert np.isnan(x).all()  # untouched
                continue
            np.testing.assert_allclose(x, ref, atol=1e-8, rtol=0)
            assert (C @ x <= lu[1] + 1e-12).all() and (C @ x >= lu[0] - 1e-12).all()
            # its multipliers: stationarity H x + g + C^T z = 0, z > 0 only on upper bounds, < 0 on lower
            np.testing.assert_allclose(H @ x + g + C.T @ z, 0.0, atol=1e-8)
            Cx = C @ x
            assert ((z <= 0) | (Cx >= lu[1] - 1e-9)).all() and ((z >= 0) | (Cx <= lu[0] + 1e-9)).all()
        near, active, x = ref + rng.uniform(-1e-6, 1e-6, n), np.zeros(rows, np.int8), np.empty(n)
        assert ik_kernel.polish(out, near, active, x, np.empty(rows))
        np.testing.assert_allclose(x, ref, atol=1e-9, rtol=0)
        assert (active == truth).all()
    for how in (ik_kernel.CERT_FREE, ik_kernel.CERT_LAST_SET, ik_kernel.CERT_SUBSET, ik_kernel.CERT_NONE):
        assert ways.get(how, 0) >= 20, ways
    # a NaN bound is never taken as satisfied: nothing is certified, the solver (and its fallback) decides
    out, H, g, C, lu = _random_qp(rng, 4, 6)
    g[:] = 0.0  # the free minimum, x = 0, satisfies every other row
    lu[0], lu[1] = -1.0, 1.0
    lu[:, 2] = np.nan
    for guess in (np.zeros(6, np.int8), np.array([0, 0, 1, 0, 0, 0], np.int8)):
        assert ik_kernel.certified_minimum(out, guess, np.empty(4), np.empty(6)) == ik_kernel.CERT_NONE


@pytest.mark.parametrize("name", ["xarm7", "panda"])
def test_heavy_weights_still_solve_exactly_without_falling_back(name):
    """Weights at the top of their range (1e6, no posture, damping 1e-12): the solver's residuals
    stall near 1e-9 on an exact solution there; the step must still accept it (no soft solve, no
    deceleration) and match the qpsolvers reference in cost."""
    import dataclasses

    cfg = ControllerConfig.load(name)
    cfg = dataclasses.replace(cfg, ik=dataclasses.replace(cfg.ik, position_weight=1e6, orientation_weight=1e6,
                                                          posture_weight=0.0, damping=1e-12))
    model = KinematicModel(cfg.model, cfg.limits)
    ik = DiffIK(model, cfg, 1 / 500)
    rng = np.random.default_rng(3)
    compared = 0
    for _ in range(40):
        q = _random_q(model, rng)
        while not ik.workspace.contains(model.fk(q)[0]):
            q = _random_q(model, rng)
        dq = rng.uniform(-0.1, 0.1, model.n) * model.velocity
        ik.frame_task.set_target(*model.fk(_random_q(model, rng)))
        prob = ik.problem(ik.configuration(q, dq))
        ref = prob.solve_reference("daqp")
        res = ik.step(q, dq)
        if ref is None:
            continue
        assert res.status == IKStatus.OK
        x, xr = res.dq, np.clip(ref, prob.lb, prob.ub)

        def cost(v):
            return 0.5 * v @ prob.H @ v + prob.g @ v

        assert cost(x) <= cost(xr) + 1e-7 * max(1.0, abs(cost(xr)))  # H spans 1e-12..1e6: x itself is loose
        compared += 1
    assert compared >= 30
    assert ik.soft_solves == 0 and ik.failures == 0


def test_fallback_decelerates_and_never_returns_nan():
    cfg = ControllerConfig.load("xarm7")
    model = KinematicModel(cfg.model, cfg.limits)
    dt = 1 / 500
    ik = DiffIK(model, cfg, dt)
    ik.frame_task.set_target(np.array([np.nan, 0, 0]), np.eye(3))  # a poisoned target
    dq = 0.5 * model.velocity
    res = ik.step(model.home, dq)
    assert res.status == IKStatus.FALLBACK and ik.failures == 1
    assert np.isfinite(res.dq).all() and np.isfinite(res.q).all()
    assert (np.abs(res.dq) <= np.abs(dq)).all()  # slower than before
    assert (np.abs(res.dq - dq) <= model.acceleration * dt + 1e-12).all()


def test_joint_limit_is_approached_and_never_crossed():
    cfg = ControllerConfig.load("xarm7")
    model = KinematicModel(cfg.model, cfg.limits)
    dt = 1 / 500
    ik = DiffIK(model, cfg, dt)
    q, dq = model.home.copy(), np.zeros(model.n)
    # push joint 4 (elbow, upper limit 3.927) by asking for a far pose: use the posture task alone
    ik.posture_task.home = model.home.copy()
    ik.posture_task.home[3] = 10.0
    ik.posture_task.weight = np.ones(model.n)
    ik.frame_task.weight = np.zeros(6)
    qs = []
    for _ in range(4000):
        res = ik.step(q, dq)
        assert (np.abs(res.dq - dq) <= model.acceleration * dt + 1e-9).all()
        q, dq = res.q, res.dq
        qs.append(q[3])
    assert max(qs) <= model.upper[3]
    assert max(qs) > model.upper[3] - 1e-3  # the posture task did push it there
    assert model.upper[3] - qs[-1] < 0.01  # it got there


def test_workspace_box_holds_against_a_target_outside():
    cfg = ControllerConfig.load("xarm7")
    model = KinematicModel(cfg.model, cfg.limits)
    dt = 1 / 500
    ik = DiffIK(model, cfg, dt)
    tr = CartesianTrajectory(cfg.trajectory, dt)
    q, dq = model.home.copy(), np.zeros(model.n)
    p0, R0 = model.fk(q)
    tr.reset(p0, R0)
    far = p0 + np.array([0.0, 0.0, -1.0])  # 1 m down: through the floor of the box (z min 0.08)
    tr.set_target(far, R0)  # NOT projected: the QP alone must hold the wall
    zs = []
    for _ in range(2000):
        ref = tr.step()
        ik.frame_task.set_target(ref.position, ref.rotation, ref.twist)
        res = ik.step(q, dq)
        q, dq = res.q, res.dq
        zs.append(model.fk(q)[0][2])
    assert min(zs) >= cfg.workspace.min[2] - 2e-3
    assert zs[-1] < cfg.workspace.min[2] + 0.01


def test_controller_errors_name_field_and_range(tmp_path):
    src = open(ControllerConfig.load("xarm7").path).read()
    cases = [
        ("acceleration = 12.0", "acceleration = -1.0", "limits.acceleration"),
        ('ee_frame = "link_eef"', 'ee_frame = "link_typo"', "model.ee_frame"),
        ('enable = "button"', 'enable = "always_on"', "supervisor.enable"),
        ("gain = 40.0", "gian = 40.0", "ik.gian"),
        ("max = [0.65, 0.40, 0.70]", "max = [0.10, 0.40, 0.70]", "workspace.max"),
        ("home = [0.0, -0.5, 0.0, 0.9, 0.0, 1.4, 0.0]", "home = [0.0, -0.5, 0.0, 9.0, 0.0, 1.4, 0.0]", "model.home"),
    ]
    for old, new, field in cases:
        assert old in src, old
        p = tmp_path / "bad.toml"
        p.write_text(src.replace(old, new))
        with pytest.raises(ConfigError) as e:
            cfg = ControllerConfig.load(str(p))
            KinematicModel(cfg.model, cfg.limits)
        assert field in str(e.value) and "allowed" in str(e.value), str(e.value)
    with pytest.raises(ConfigError, match="xarm7"):
        ControllerConfig.load("no_such_robot")


def test_kinematics_results_do_not_change_when_the_model_moves_on(robot):
    """A kept EE pose is a value: Pinocchio's oMf is overwritten by the next pass, ours must not be."""
    cfg, model = robot
    rng = np.random.default_rng(11)
    q0 = _random_q(model, rng)
    k0 = model.kinematics(q0)
    p, R, J = k0.position.copy(), k0.rotation.copy(), k0.jacobian.copy()
    for _ in range(3):
        model.kinematics(_random_q(model, rng))
    np.testing.assert_array_equal(k0.position, p)
    np.testing.assert_array_equal(k0.rotation, R)
    np.testing.assert_array_equal(k0.jacobian, J)
    assert model.kinematics(q0.copy()).position.tolist() == p.tolist()


def _assert_same_qp(a, b, what):
    for name in ("H", "g", "C", "l", "u", "lb", "ub"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, (what, name)
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12, err_msg=f"{what}: {name}")


def test_kinematics_takes_lists_and_integer_arrays_as_floats(robot):
    """The same kinematics for a list, an integer array and floats (Pinocchio itself refuses lists)."""
    cfg, model = robot
    q = np.round(model.home).astype(int)
    q = np.clip(q, np.ceil(model.lower), np.floor(model.upper)).astype(int)
    want = model.kinematics(q.astype(float))
    for given in (q, q.tolist()):
        got = model._kinematics(given)
        np.testing.assert_allclose(got.position, want.position, atol=1e-12)
        np.testing.assert_allclose(got.jacobian, want.jacobian, atol=1e-12)


def test_compiled_qp_equals_the_tasks_and_limits(robot):
    """The control path's compiled QP is the one the Task and Limit objects define, tracking and
    braking, inside, at and outside the joint limits, at rest and moving fast, with half-spaces."""
    import dataclasses

    cfg, model = robot
    hs = np.array([[0.0, 0.0, -1.0, -0.05], [1.0, 1.0, 0.0, 0.6]])  # z >= 5 cm, x + y <= 0.6 / sqrt(2) m
    rng = np.random.default_rng(12)
    span = model.upper - model.lower
    for ws in (cfg.workspace, dataclasses.replace(cfg.workspace, halfspaces=hs)):
        ik = DiffIK(model, dataclasses.replace(cfg, workspace=ws), 1 / 500)
        for i in range(200):
            q = rng.uniform(model.lower - 0.1 * span, model.upper + 0.1 * span) if i % 3 else _random_q(model, rng)
            if i % 7 == 0:
                q = np.where(rng.random(model.n) < 0.5, model.lower, model.upper)
            dq = rng.uniform(-1.5, 1.5, model.n) * model.velocity * (i % 2)
            p, R = model.fk(_random_q(model, rng))
            ik.frame_task.set_target(p + rng.normal(0, 0.3, 3), R, rng.normal(size=6) * (i % 2))
            c = ik.configuration(q, dq)
            for tracking in (True, False):
                fast, ref = ik.compiled_problem(c, tracking), ik.problem(c, tracking)
                _assert_same_qp(fast, ref, f"sample {i} tracking={tracking}")
                assert (fast.lb <= fast.ub).all()


def test_compiled_qp_follows_weights_gains_and_posture_changes():
    cfg = ControllerConfig.load("xarm7")
    model = KinematicModel(cfg.model, cfg.limits)
    ik = DiffIK(model, cfg, 1 / 500)
    q = model.home + 0.2
    p, R = model.fk(model.home)
    ik.frame_task.set_target(p + 0.05, R)
    ik.frame_task.weight = [2.0, 2.0, 2.0, 0.0, 0.0, 0.5]
    ik.frame_task.gain = 7  # an int: taken as a float
    ik.posture_task.weight = np.linspace(0.1, 1.0, model.n)
    ik.posture_task.gain = 3.0
    ik.posture_task.home = (model.home + 0.3).tolist()  # a list: copied as float64
    ik.damping = 0.25
    c = ik.configuration(q, np.zeros(model.n))
    _assert_same_qp(ik.compiled_problem(c), ik.problem(c), "after changes")


def test_the_control_path_never_compiles_and_takes_any_float_input():
    """The compiled functions are built at import; targets given as lists, float32, read-only or
    strided arrays are taken as they are, without a compile (a 0.5 s stall) or an error mid-loop."""
    from teledex_rt.ik import kernel as ik_kernel

    cfg = ControllerConfig.load("panda")
    model = KinematicModel(cfg.model, cfg.limits)
    ik = DiffIK(model, cfg, 1 / 500)
    p, R = model.fk(model.home)
    ro = p.copy()
    ro.flags.writeable = False
    strided = np.repeat(p, 2)[::2]
    targets = [(list(p), R.tolist(), None), (p.astype(np.float32), R.astype(np.float32), np.zeros(6, np.float32)),
               (ro, np.asfortranarray(R), [0.0] * 6), (strided, R, np.zeros(12)[::2])]
    q, dq = model.home.copy(), np.zeros(model.n)
    for tp, tR, ff in targets:
        ik.frame_task.set_target(tp, tR, ff)
        for tracking in (True, False):
            res = ik.step(q, dq, tracking=tracking)
            assert res.status == IKStatus.OK
            q, dq = res.q, res.dq
    assert len(ik_kernel.assemble.signatures) == 1 and len(ik_kernel.integrate.signatures) == 1
    assert len(ik_kernel.certified_minimum.signatures) == 1 and len(ik_kernel.polish.signatures) == 1


def test_task_objectives_are_the_least_squares_of_error_and_jacobian(robot):
    """Each task's (H, c) is J^T W J and -J^T W e (the posture task's shortcut included)."""
    cfg, model = robot
    ik = DiffIK(model, cfg, 1 / 500)
    rng = np.random.default_rng(13)
    q = _random_q(model, rng)
    p, R = model.fk(_random_q(model, rng))
    ik.frame_task.set_target(p, R, rng.normal(size=6))
    c = ik.configuration(q, np.zeros(model.n))
    for task in ik.tasks:
        J, e, W = task.compute_jacobian(c), task.compute_error(c), np.diag(task.weight)
        obj = task.compute_qp_objective(c)
        np.testing.assert_allclose(obj.H, J.T @ W @ J, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(obj.c, -J.T @ W @ e, rtol=1e-12, atol=1e-15)


def test_task_weights_cannot_be_changed_in_place_only_replaced():
    """Cached objective terms follow a new weight; an in-place edit fails loudly instead of being ignored."""
    cfg = ControllerConfig.load("xarm7")
    model = KinematicModel(cfg.model, cfg.limits)
    ik = DiffIK(model, cfg, 1 / 500)
    with pytest.raises(ValueError):
        ik.posture_task.weight[:] = 1.0
    c = ik.configuration(model.home + 0.1, np.zeros(model.n))
    ik.posture_task.weight = np.full(model.n, 2.0)
    ik.posture_task.gain = 3.0
    obj = ik.posture_task.compute_qp_objective(c)
    np.testing.assert_allclose(np.diag(obj.H), 2.0)
    np.testing.assert_allclose(obj.c, 2.0 * 3.0 * 0.1, rtol=1e-12)  # W gain (q - home)


def test_the_kernels_still_build_where_numba_has_nowhere_to_cache():
    """A read-only install without a home directory: numba finds no cache location; the
    kernels then compile at import instead of failing it."""
    import subprocess
    import sys

    code = (
        "import numba.core.caching as c\n"
        "impl = getattr(c, 'CacheImpl', None) or c._CacheImpl\n"  # (numba < 0.61: _CacheImpl)
        "impl._locator_classes = []\n"  # what numba sees when nothing is writable
        "import numpy as np\n"
        "from teledex_rt.ik import kernel as k\n"
        "q = np.zeros(2); out = np.empty(2)\n"
        "c = k.pack_constants(0.5, q + 1, q - 1, np.ones(2), np.ones(2), np.zeros((6, 4)), 0.0, 0.0, 0.0)\n"
        "assert k.integrate(np.ones(2), -q - 1, q + 1, q, 0.5, c, out, np.empty(2))\n"
        "print(out.tolist(), k.assemble.signatures != [])\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["[0.5,", "0.5]", "True"]


def _jerk_run(cfg, model, steps=600):
    """The IK chasing targets that jump between two far poses every 50 ticks; returns the joint
    jerk of its commands [rad/s^3] (max over joints and ticks)."""
    dt = 1 / cfg.rate
    ik = DiffIK(model, cfg, dt)
    p0, R0 = model.fk(model.home)
    q, dq, qs = model.home.copy(), np.zeros(model.n), []
    for k in range(steps):
        off = np.array([0.15, -0.15, 0.1]) if (k // 50) % 2 else np.array([-0.1, 0.15, -0.1])
        ik.frame_task.set_target(p0 + off, R0)
        res = ik.step(q, dq, tracking=(k % 170) < 150)  # and brake to rest now and then
        q, dq = res.q, res.dq
        qs.append(q)
    v = np.diff(np.array(qs), axis=0) / dt
    a = np.diff(v, axis=0) / dt
    return np.abs(np.diff(a, axis=0) / dt).max()


def test_a_jerk_limit_bounds_the_joint_jerk_of_every_command():
    """fr3.toml sets [limits] jerk (a Franka aborts a motion over its 5000 rad/s^3): the commands
    respect it exactly, in tracking and braking; the same controller without it does not."""
    import dataclasses

    cfg = ControllerConfig.load("fr3")
    model = KinematicModel(cfg.model, cfg.limits)
    assert _jerk_run(cfg, model) <= 4000.0 * (1 + 1e-9)
    free = dataclasses.replace(cfg.limits, jerk=None)
    assert _jerk_run(cfg, KinematicModel(cfg.model, free)) > 6000.0


def test_the_jerk_window_is_the_same_in_the_definition_and_the_compiled_path():
    cfg = ControllerConfig.load("fr3")
    model = KinematicModel(cfg.model, cfg.limits)
    ik = DiffIK(model, cfg, 1 / cfg.rate)
    rng = np.random.default_rng(5)
    p, R = model.fk(model.home)
    ik.frame_task.set_target(p + 0.05, R)
    for _ in range(5):
        q = model.home + rng.normal(scale=0.1, size=model.n)
        c = ik.configuration(q, rng.normal(scale=0.3, size=model.n), rng.normal(scale=4.0, size=model.n))
        for tracking in (True, False):
            a, b = ik.problem(c, tracking), ik.compiled_problem(c, tracking)
            np.testing.assert_allclose(a.lb, b.lb, atol=1e-12)
            np.testing.assert_allclose(a.ub, b.ub, atol=1e-12)


def test_acceleration_and_jerk_limits_are_checked_at_construction():
    from teledex_rt.ik import JointAccelerationLimit

    with pytest.raises(ConfigError, match="limits.jerk"):
        JointAccelerationLimit(np.ones(3), np.array([1.0, -1.0, 1.0]))
    with pytest.raises(ConfigError, match="limits.acceleration"):
        JointAccelerationLimit(np.array([1.0, np.nan, 1.0]))


def _elbow_task(n: int, joint: int, value: float, weight: float, gain: float):
    """A task kind the IK does not know: keep one joint (the xArm7's elbow, joint4) near a value,
    written the way a user writes one (a Task subclass with its error and Jacobian)."""
    from teledex_rt.ik import Task

    class _Elbow(Task):
        def __init__(self):
            self.weight = np.array([weight])

        def compute_error(self, configuration):
            return np.array([gain * (value - configuration.q[joint])])

        def compute_jacobian(self, configuration):
            J = np.zeros((1, n))
            J[0, joint] = 1.0
            return J

    return _Elbow()


def test_a_new_task_kind_changes_what_step_does_and_equals_its_definition():
    """Adding a task to ik.tasks (here one the IK has never heard of) changes step() itself; the step's QP
    is still exactly the one the objects define; removing it restores the old step bit for bit."""
    from teledex_rt.ik import JointVelocityLimit

    cfg = ControllerConfig.load("xarm7")
    model = KinematicModel(cfg.model, cfg.limits)
    ik = DiffIK(model, cfg, 1 / 500)
    p, R = model.fk(model.home)
    ik.frame_task.set_target(p + np.array([0.0, 0.05, 0.02]), R)
    q, dq = model.home.copy(), np.zeros(model.n)

    def run(steps=300):
        ik.reset()
        x, v = q.copy(), dq.copy()
        for _ in range(steps):
            r = ik.step(x, v)
            x, v = r.q, r.dq
        return x

    base = run()
    elbow = _elbow_task(model.n, 3, model.home[3] + 0.3, 5.0, 10.0)
    original = ik.tasks
    ik.tasks = (*ik.tasks, elbow)
    c = ik.configuration(q + 0.1, dq + 0.05)
    _assert_same_qp(ik.compiled_problem(c), ik.problem(c), "with the new task")
    moved = run()
    assert moved[3] - base[3] > 0.1  # the elbow is pulled toward home + 0.3 rad (the EE task uses the redundancy)
    ik.tasks = original
    assert np.array_equal(run(), base)
    # a limit added the same way: a slower box on dq, honoured by the step
    ik.reset()
    slow = JointVelocityLimit(0.1 * model.velocity)
    ik.limits = (*ik.limits, slow)
    c = ik.configuration(q, dq)
    _assert_same_qp(ik.compiled_problem(c), ik.problem(c), "with the new limit")
    r = ik.step(q, dq)
    assert np.all(np.abs(r.dq) <= 0.1 * model.velocity + 1e-9) and np.abs(r.dq).max() > 0
    with pytest.raises(ConfigError, match="every built-in limit kept"):
        ik.limits = ik.limits[:3]  # the workspace removed: refused where it is assigned, never in a step
    assert len(ik.limits) == 5  # unchanged
    with pytest.raises(ConfigError, match="Task objects"):
        ik.tasks = (*ik.tasks, "not a task")
    bad = _elbow_task(model.n, 3, 0.0, 5.0, 10.0)
    bad.weight = np.array([-1.0])
    with pytest.raises(ConfigError, match=r"DiffIK.tasks\[2\].weight"):
        ik.tasks = (*ik.tasks, bad)  # a negative weight: refused where it is added
    assert ik.tasks == original


def test_task_weights_and_gains_are_checked_at_construction():
    from teledex_rt.ik import FrameTask, PostureTask

    with pytest.raises(ConfigError, match="FrameTask.weight"):
        FrameTask(-1.0, 0.1, 10.0)
    with pytest.raises(ConfigError, match="FrameTask.gain"):
        FrameTask(1.0, 0.1, float("nan"))
    with pytest.raises(ConfigError, match="PostureTask.gain"):
        PostureTask(np.zeros(3), 1.0, -2.0)
    t = PostureTask(np.zeros(3), 1.0, 1.0)
    with pytest.raises(ConfigError, match="PostureTask.weight"):
        t.weight = [1.0, -1.0, 0.0]
