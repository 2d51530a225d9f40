"""Arm pipeline control tick: per-stage compute time, and the IK step against pink and mink.

Deterministic input: the bundled phone trace (``teledex_rt.link.synth.bundled_trace()``) replayed
on trace time through :class:`teledex_rt.pipeline.Pipeline` (``teledex_rt.loop.replay``), for each
robot (``controllers/xarm7.toml``, ``controllers/panda.toml``; models from example-robot-data).

1. Stages of our tick, over the ticks (or samples) while the pipeline is tracking, after a warm-up
   replay, pooled over several replays (the robots' replays interleaved, one robot after the other in
   each round, so the machine's noisy stretches fall on every robot alike): the filter (``PoseFilter.update``, once per phone sample),
   the mapping (``Mapping.target``, once per sample), the coming tick's reference
   (``CartesianTrajectory.prepare``, per tick, in the slack), and per tick ``Tick.timings``: trajectory
   (the prepared reference taken), ik (QP build + solve + FK of the command), qp (the solve alone: the
   certified minimum: the cost's own minimum or the KKT point of the binding rows, else proxsuite) and total.
2. The same end-effector reference (position, rotation and feedforward twist the IK got on each
   tracking tick, recorded from the pipeline) fed, segment by segment from the same start
   configuration, to three differential-IK steps at the same dt:
   - ours: ``DiffIK.step`` (``frame_task.set_target`` + ``step``),
   - pink (``pip install pin-pink``): ``FrameTask`` + ``PostureTask``, ``ConfigurationLimit`` +
     ``VelocityLimit``, ``solve_ik`` + ``integrate_inplace`` on the same URDF (non-controlled
     joints locked with ``buildReducedModel``),
   - mink (``pip install mink``): the same tasks and limits on the MuJoCo model of the controller
     file (``build_scene``); locked joints frozen with ``DofFreezingTask`` constraints.
   Weights are ours converted (pink/mink costs are square roots of our quadratic weights; our
   damping is the same number in their displacement units); their limits are set to ours. Their
   frame-task gain (pink/mink have no velocity feedforward) is picked by a sweep: the gain with the
   lowest median tracking error. Step time = ``time.perf_counter`` around set_target + solve +
   integrate (each includes one kinematics pass); tracking error = EE position (our FK) after the
   step vs the step's reference.

Ratios are against ours measured in the same run, interleaved; absolute times depend on the machine
and are never asserted.

    python benchmarks/bench_arm.py [--quick] [--json PATH] [--robots xarm7,panda] [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import gc
import importlib.metadata
import io
import json
import logging
import math
import os
import platform
import pstats
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from teledex_rt.config import ControllerConfig
from teledex_rt.ik import DiffIK, KinematicModel
from teledex_rt.link import read_trace
from teledex_rt.link.synth import bundled_trace
from teledex_rt.loop import replay
from teledex_rt.models import find_model
from teledex_rt.pipeline import Pipeline, Status, rotation_to_quat_wxyz

RESULTS = Path(__file__).resolve().parent / "results"
GAIN_SWEEP = (None, 0.25, 0.5, 1.0)  # None: the gain equivalent to ours (ik.gain * dt, capped at 1)
PACKAGES = ("teledex-rt", "numpy", "pin", "proxsuite", "ruckig", "mujoco", "pin-pink", "mink", "qpsolvers", "daqp")


# ----------------------------------------------------------------------------- helpers
def stats_us(seconds) -> dict:
    a = np.asarray(seconds, dtype=float) * 1e6
    if a.size == 0:
        return {"n": 0, "median": math.nan, "p99": math.nan, "max": math.nan}
    return {"n": int(a.size), "median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def stats_err(values) -> dict:
    a = np.asarray(values, dtype=float)
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def version(pkg: str) -> str | None:
    try:
        return importlib.metadata.version(pkg)
    except importlib.metadata.PackageNotFoundError:
        return None


def machine_info() -> dict:
    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    return {
        "cores": os.cpu_count(),
        "usable_cores": usable,
        "cpu": cpu,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "loadavg_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "packages": {p: version(p) for p in PACKAGES},
        "importable": {lib: available(lib) for lib in ("pink", "mink")},
    }


def fixed_workload(target_us: float, n: int) -> dict:
    """The machine's own jitter: a constant numpy workload of about target_us, timed n times.

    The same instructions every run, so its p99 / median is what the machine (a shared VM's
    scheduling, interrupts, caches) adds to any computation of that length: the floor under our
    tick's p99.
    """
    A = np.eye(7) * 0.5 + 0.01
    x0 = np.ones(7)

    def work(k: int) -> None:
        x = x0
        for _ in range(k):
            x = A @ x
            x /= x.max()

    k = 1
    while True:  # calibrate the loop count to the target median
        t = []
        for _ in range(200):
            t0 = time.perf_counter()
            work(k)
            t.append(time.perf_counter() - t0)
        med = float(np.median(t)) * 1e6
        if med >= target_us or k > 100_000:
            break
        k = max(k + 1, int(k * target_us / max(med, 1e-3)))
    times = []
    gc.collect()
    for _ in range(n):
        t0 = time.perf_counter()
        work(k)
        times.append(time.perf_counter() - t0)
    return stats_us(times)


def rotation_error(R_ref: np.ndarray, R: np.ndarray) -> float:
    """Angle between two rotations [rad]."""
    c = (np.trace(R_ref.T @ R) - 1.0) / 2.0
    return float(math.acos(max(-1.0, min(1.0, c))))


# ----------------------------------------------------------------------------- 1. the pipeline
@dataclass
class Segment:
    """One tracking stretch of the replay: start state and the reference of each tick."""

    q0: np.ndarray
    dq0: np.ndarray
    refs: list = field(default_factory=list)  # (position, rotation, feedforward twist)
    q: list = field(default_factory=list)  # the pipeline's command after each tick (sanity check)


def replay_pipeline(cfg: ControllerConfig, items: list, record: bool = False) -> dict:
    """One replay; the stage times of the tracking ticks, and (record) the EE reference by segment."""
    p = Pipeline(cfg)
    times = {"filter": [], "mapping": [], "plan": [], "prepare": [], "trajectory": [], "ik": [], "qp": [], "total": [],
             "total_plan_in_tick": [], "total_after_samples": [], "total_other": []}
    filt_update, map_target, plan, prepare = p.filter.update, p.mapping.target, p.trajectory.set_target, p.trajectory.prepare
    feed_many, tick_fn = p.feed_many, p.tick
    where = {"fed": False, "in_tick": False, "plan_in_tick": False}  # what came before / inside each tick

    def timed_filter(*a, **k):
        tracking = p.status == Status.TRACKING
        t0 = time.perf_counter()
        out = filt_update(*a, **k)
        if tracking:
            times["filter"].append(time.perf_counter() - t0)
        return out

    def timed_mapping(*a, **k):
        t0 = time.perf_counter()
        out = map_target(*a, **k)
        times["mapping"].append(time.perf_counter() - t0)  # only called while tracking
        return out

    def timed_plan(*a, **k):
        t0 = time.perf_counter()
        out = plan(*a, **k)
        times["plan"].append(time.perf_counter() - t0)  # a new target: its ruckig plan
        where["plan_in_tick"] |= where["in_tick"]  # a missed frame's prediction, planned inside the tick
        return out

    def timed_prepare():
        t0 = time.perf_counter()
        prepare()
        times["prepare"].append(time.perf_counter() - t0)  # the coming tick's reference, sampled in the slack

    def noted_feed(items, *a, **k):
        where["fed"] = True
        return feed_many(items, *a, **k)

    def noted_tick(t):
        where["in_tick"] = True
        try:
            return tick_fn(t)
        finally:
            where["in_tick"] = False

    p.filter.update = timed_filter  # instance attributes: this pipeline only
    p.mapping.target = timed_mapping
    p.trajectory.set_target, p.trajectory.prepare = timed_plan, timed_prepare
    p.feed_many, p.tick = noted_feed, noted_tick
    segments: list[Segment] = []
    q_prev, dq_prev = p.q.copy(), p.dq.copy()
    was_tracking = False
    finals = []
    gc.collect()
    for tick in replay(items, p):
        tracking = tick.status == Status.TRACKING
        if tracking:
            tm = tick.timings
            for k in ("trajectory", "ik", "qp", "total"):
                times[k].append(getattr(tm, k))
            kind = ("total_plan_in_tick" if where["plan_in_tick"] else
                    "total_after_samples" if where["fed"] else "total_other")
            times[kind].append(tm.total)
            if record:
                if not was_tracking:
                    segments.append(Segment(q_prev, dq_prev))
                ft = p.ik.frame_task
                segments[-1].refs.append((np.array(ft.target_position, float), np.array(ft.target_rotation, float),
                                          np.array(ft.feedforward, float)))
                segments[-1].q.append(tick.q.copy())
        was_tracking = tracking
        where["fed"] = where["plan_in_tick"] = False
        q_prev, dq_prev = tick.q.copy(), tick.dq.copy()
        finals.append(tick.q)
    return {"times": times, "segments": segments, "final_q": np.array(finals), "counters": p.counters}


# ----------------------------------------------------------------------------- 2. the IK steps
class OursIK:
    name = "ours"

    def __init__(self, cfg: ControllerConfig, dt: float):
        self.model = KinematicModel(cfg.model, cfg.limits)
        self.ik = DiffIK(self.model, cfg, dt)
        self.settings = {
            "solver": "certified minimum, else proxsuite dense (warm start, eps_abs 1e-9)",
            "position_weight": cfg.ik.position_weight, "orientation_weight": cfg.ik.orientation_weight,
            "posture_weight": cfg.ik.posture_weight, "posture_gain_per_s": cfg.ik.posture_gain,
            "gain_per_s": self.ik.frame_task.gain, "feedforward": True, "damping": self.ik.damping,
            "limits": "position (braking), velocity, acceleration, workspace box",
        }
        self.failures = 0

    def start(self, q0: np.ndarray, dq0: np.ndarray) -> None:
        self.ik.reset()
        self.q, self.dq = q0.copy(), dq0.copy()

    def step(self, p: np.ndarray, R: np.ndarray, ff: np.ndarray) -> np.ndarray:
        self.ik.frame_task.set_target(p, R, ff)
        res = self.ik.step(self.q, self.dq)
        self.q, self.dq = res.q, res.dq
        return res.q


def equivalent_gain(cfg: ControllerConfig, dt: float) -> float:
    """Our feedback gain [1/s] as the dimensionless per-step gain of pink/mink."""
    return min(1.0, min(cfg.ik.gain, 1.0 / dt) * dt)


class PinkIK:
    name = "pink"

    def __init__(self, cfg: ControllerConfig, dt: float, ours: KinematicModel, solver: str, gain: float):
        import pink
        from pink.limits import ConfigurationLimit, VelocityLimit
        from pink.tasks import FrameTask, PostureTask

        self.pink, self.dt, self.solver = pink, dt, solver
        full = pin.buildModelFromUrdf(find_model(cfg.model.source, cfg.model.base_dir))
        q_lock = pin.neutral(full)
        for jn, val in cfg.model.locked.items():
            q_lock[full.joints[full.getJointId(jn)].idx_q] = val
        others = [full.getJointId(full.names[i]) for i in range(1, full.njoints) if full.names[i] not in cfg.model.joints]
        model = pin.buildReducedModel(full, others, q_lock) if others else full
        names = [model.names[i] for i in range(1, model.njoints)]
        if tuple(names) != tuple(cfg.model.joints):
            raise RuntimeError(f"reduced model joints {names} != controller joints {cfg.model.joints}")
        frame = cfg.model.ee_frame
        if np.any(cfg.model.ee_offset):  # the same EE point as ours
            fid = model.getFrameId(frame)
            f = model.frames[fid]
            model.addFrame(pin.Frame("teledex_ee", f.parentJoint, fid,
                                     f.placement * pin.SE3(np.eye(3), np.asarray(cfg.model.ee_offset)),
                                     pin.FrameType.OP_FRAME))
            frame = "teledex_ee"
        # our limits (margin included) and velocity limits
        model.lowerPositionLimit = np.array(ours.lower)
        model.upperPositionLimit = np.array(ours.upper)
        model.velocityLimit = np.array(ours.velocity)
        self.model, self.data, self.frame = model, model.createData(), frame
        self.frame_task = FrameTask(frame, position_cost=math.sqrt(cfg.ik.position_weight),
                                    orientation_cost=math.sqrt(cfg.ik.orientation_weight), gain=gain)
        posture = PostureTask(cost=math.sqrt(cfg.ik.posture_weight), gain=min(1.0, cfg.ik.posture_gain * dt))
        posture.set_target(np.array(ours.home))
        self.tasks = [self.frame_task, posture]
        self.limits = [ConfigurationLimit(model), VelocityLimit(model)]
        self.damping = cfg.ik.damping
        # base frame != model root: targets are given in the base frame
        self.T_world_base = None if ours._T_base_inv is None else ours._T_base_inv.inverse()
        self.settings = {
            "solver": solver, "frame": frame, "position_cost": math.sqrt(cfg.ik.position_weight),
            "orientation_cost": math.sqrt(cfg.ik.orientation_weight), "posture_cost": math.sqrt(cfg.ik.posture_weight),
            "frame_task_gain": gain, "posture_task_gain": min(1.0, cfg.ik.posture_gain * dt), "lm_damping": 0.0,
            "damping": self.damping, "limits": "ConfigurationLimit(config_limit_gain=0.5) on our position limits, "
                                               "VelocityLimit on our velocity limits",
        }
        self.failures = 0

    def start(self, q0: np.ndarray, dq0: np.ndarray) -> None:
        self.conf = self.pink.Configuration(self.model, self.data, np.array(q0))

    def step(self, p: np.ndarray, R: np.ndarray, ff: np.ndarray) -> np.ndarray:
        T = pin.SE3(R, p)
        if self.T_world_base is not None:
            T = self.T_world_base * T
        self.frame_task.set_target(T)
        try:
            v = self.pink.solve_ik(self.conf, self.tasks, self.dt, solver=self.solver, damping=self.damping,
                                   limits=self.limits)
        except Exception:  # noqa: BLE001 - NoSolutionFound, NotWithinConfigurationLimits: count, stay
            self.failures += 1
            return self.conf.q
        self.conf.integrate_inplace(v, self.dt)
        return self.conf.q


class MinkIK:
    name = "mink"

    def __init__(self, cfg: ControllerConfig, dt: float, ours: KinematicModel, solver: str, gain: float):
        import mujoco
        import mink

        from teledex_rt.robot.mujoco_scene import build_scene

        if np.any(cfg.model.ee_offset):
            raise RuntimeError("mink: a controller file with an ee_offset needs a site (not done here)")
        self.mink, self.dt, self.solver = mink, dt, solver
        path = find_model(cfg.model.source, cfg.model.base_dir)
        m = build_scene(path, cfg.model.joints, cfg.model.home, kp=cfg.sim.kp, kv=cfg.sim.kv,
                        armature=cfg.sim.armature)
        jids = [m.joint(j).id for j in cfg.model.joints]
        self.qadr = np.array([m.jnt_qposadr[j] for j in jids])
        # our position limits on the controlled joints; the others are frozen by a constraint instead
        for k, j in enumerate(jids):
            m.jnt_range[j] = (ours.lower[k], ours.upper[k])
        frozen = [int(m.jnt_dofadr[j]) for j in range(m.njnt)
                  if j not in jids and int(m.jnt_type[j]) in (int(mujoco.mjtJoint.mjJNT_HINGE),
                                                              int(mujoco.mjtJoint.mjJNT_SLIDE))]
        for j in range(m.njnt):
            if j not in jids:
                m.jnt_limited[j] = 0
        self.model = m
        key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "home")
        self.qpos_home = m.key_qpos[key].copy()
        if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, cfg.model.ee_frame) < 0:
            raise RuntimeError(f"mink: no body {cfg.model.ee_frame!r} in the MuJoCo model")
        self.frame_task = mink.FrameTask(cfg.model.ee_frame, "body", position_cost=math.sqrt(cfg.ik.position_weight),
                                         orientation_cost=math.sqrt(cfg.ik.orientation_weight), gain=gain)
        posture = mink.PostureTask(m, cost=math.sqrt(cfg.ik.posture_weight), gain=min(1.0, cfg.ik.posture_gain * dt))
        posture.set_target(self.qpos_home)
        self.tasks = [self.frame_task, posture]
        self.limits = [mink.ConfigurationLimit(m),
                       mink.VelocityLimit(m, {j: float(v) for j, v in zip(cfg.model.joints, ours.velocity)})]
        self.constraints = [mink.DofFreezingTask(m, frozen)] if frozen else None
        self.damping = cfg.ik.damping
        self.T_world_base = None if ours._T_base_inv is None else ours._T_base_inv.inverse()
        self.conf = mink.Configuration(m)
        self.settings = {
            "solver": solver, "frame": f"body {cfg.model.ee_frame}", "position_cost": math.sqrt(cfg.ik.position_weight),
            "orientation_cost": math.sqrt(cfg.ik.orientation_weight), "posture_cost": math.sqrt(cfg.ik.posture_weight),
            "frame_task_gain": gain, "posture_task_gain": min(1.0, cfg.ik.posture_gain * dt), "lm_damping": 0.0,
            "damping": self.damping, "frozen_dofs": frozen, "model_neq": int(m.neq),
            "limits": "ConfigurationLimit(gain=0.95) on our position limits, VelocityLimit on our velocity limits"
                      + (", DofFreezingTask constraint on the locked joints" if frozen else ""),
        }
        self.failures = 0

    def start(self, q0: np.ndarray, dq0: np.ndarray) -> None:
        qpos = self.qpos_home.copy()
        qpos[self.qadr] = q0
        self.conf.update(qpos)

    def step(self, p: np.ndarray, R: np.ndarray, ff: np.ndarray) -> np.ndarray:
        mink = self.mink
        if self.T_world_base is not None:
            T = self.T_world_base * pin.SE3(R, p)
            R, p = T.rotation, T.translation
        self.frame_task.set_target(mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(R), p))
        try:
            v = mink.solve_ik(self.conf, self.tasks, self.dt, self.solver, damping=self.damping, limits=self.limits,
                              constraints=self.constraints)
        except Exception:  # noqa: BLE001 - NoSolutionFound, NotWithinConfigurationLimits: count, stay
            self.failures += 1
            return self.conf.q[self.qadr]
        self.conf.integrate_inplace(v, self.dt)
        return self.conf.q[self.qadr]


def run_ik(runner, segments: list[Segment], fk: KinematicModel, timed: bool = True) -> dict:
    """Feed every segment's reference to one IK; step times and tracking errors (our FK)."""
    times, qs = [], []
    failures0 = runner.failures
    gc.collect()
    for seg in segments:
        runner.start(seg.q0, seg.dq0)
        for p, R, ff in seg.refs:
            t0 = time.perf_counter()
            q = runner.step(p, R, ff)
            t1 = time.perf_counter()
            times.append(t1 - t0)
            qs.append(np.array(q))
    pos_err, rot_err, next_err = [], [], []
    i = 0
    for seg in segments:
        for k, (p, R, _) in enumerate(seg.refs):
            pe, Re = fk.fk(qs[i + k])
            pos_err.append(float(np.linalg.norm(pe - p)) * 1e3)
            rot_err.append(rotation_error(R, Re) * 1e3)
            if k + 1 < len(seg.refs):  # a lead of one tick shows here
                next_err.append(float(np.linalg.norm(pe - seg.refs[k + 1][0])) * 1e3)
        i += len(seg.refs)
    return {"times": times, "q": np.array(qs), "pos_err_mm": pos_err, "rot_err_mrad": rot_err, "next_ref_err_mm": next_err,
            "failures": runner.failures - failures0}


# ----------------------------------------------------------------------------- our tick, broken down
def breakdown(cfg: ControllerConfig, segments: list[Segment], dt: float) -> dict:
    """Where our IK part of the tick spends its time, in the tick's order ([us] per tick).

    Uses DiffIK's pieces (kinematics, _assemble, _solve, _integrate) the way
    ``DiffIK.step`` does, then the FK of the command as ``Pipeline.tick`` does (its kinematics
    are reused by the next tick's step).
    """

    ours = OursIK(cfg, dt)
    ik, model = ours.ik, ours.model
    parts = {"kinematics at q (cached from the previous tick's FK)": [],
             "QP assembly (log3 + one compiled call: 2 tasks, 4 limits)": [],
             "QP solve (the certified minimum; where none certifies, proxsuite update + solve + polish)": [],
             "clip + integrate (compiled)": [],
             "FK + Jacobian of the command (KinematicModel.fk)": [],
             "  of which pinocchio computeFrameJacobian (C++ call)": [], "quaternion of the command": []}
    keys = list(parts)
    iters: list[int] = []
    free0, active0 = ik.free_solves, ik.active_set_solves
    gc.collect()
    for seg in segments:
        ours.start(seg.q0, seg.dq0)
        q, dq = ours.q, ours.dq
        for p, R, ff in seg.refs:
            ik.frame_task.set_target(p, R, ff)
            t0 = time.perf_counter()
            conf = ik.configuration(q, dq)
            t1 = time.perf_counter()
            ik._assemble(conf, True)
            t2 = time.perf_counter()
            n_prox = ik.solves
            x = ik._solve()
            t3 = time.perf_counter()
            if ik.solves > n_prox:  # proxsuite solved it
                iters.append(int(ik._qp.results.info.iter))
            if x is None:
                x = np.zeros(model.n)
            q_next, dq = np.empty(model.n), np.empty(model.n)
            ik._integrate(x, ik._lb, ik._ub, q, q_next, dq)
            q = q_next
            t4 = time.perf_counter()
            qf = model._full(q).copy()
            t5 = time.perf_counter()
            pin.computeFrameJacobian(model.model, model.data, qf, model.ee_frame, pin.LOCAL_WORLD_ALIGNED)
            t6 = time.perf_counter()
            _, Re = model.fk(q)
            t7 = time.perf_counter()
            rotation_to_quat_wxyz(Re)
            t8 = time.perf_counter()
            for k, v in zip(keys, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t7 - t6, t6 - t5, t8 - t7)):
                parts[k].append(v)
    it = np.array(iters if iters else [0])
    n = len(parts[keys[0]])
    return ({k: stats_us(v) for k, v in parts.items()},
            {"median": float(np.median(it)), "p99": float(np.percentile(it, 99)), "max": int(it.max()),
             "solves": len(iters), "qps": n, "free": ik.free_solves - free0, "active_set": ik.active_set_solves - active0})


def profile_ours(cfg: ControllerConfig, segments: list[Segment], dt: float, top: int = 25) -> str:
    """cProfile of our IK step over the whole reference (text, sorted by own time)."""
    ours = OursIK(cfg, dt)
    pr = cProfile.Profile()
    pr.enable()
    for seg in segments:
        ours.start(seg.q0, seg.dq0)
        for p, R, ff in seg.refs:
            ours.step(p, R, ff)
    pr.disable()
    s = io.StringIO()
    pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(top)
    return s.getvalue()


# ----------------------------------------------------------------------------- one robot
def available(lib: str) -> bool:
    try:
        __import__(lib)
        return True
    except ImportError:
        return False


def replay_pipelines(names: list[str], items: list, repeats: int) -> dict:
    """Part 1 for every robot: a warm-up replay each (it also records the reference), then ``repeats``
    rounds in which every robot is replayed once, in turn, so a stretch of the machine's noise falls on
    all of them alike. Returns, per robot, the warm-up, the pooled stage times, and whether every
    replay gave the warm-up's commands bit for bit."""
    cfgs = {n: ControllerConfig.load(n) for n in names}
    out = {n: {"warm": replay_pipeline(cfgs[n], items, record=True), "deterministic": True} for n in names}
    for n in names:
        out[n]["stage_times"] = {k: [] for k in out[n]["warm"]["times"]}
    for _ in range(repeats):
        for n in names:
            r = replay_pipeline(cfgs[n], items)
            for k, v in r["times"].items():
                out[n]["stage_times"][k].extend(v)
            out[n]["deterministic"] &= bool(np.array_equal(r["final_q"], out[n]["warm"]["final_q"]))
    return out


def bench_robot(name: str, items: list, repeats: int, solvers: tuple[str, ...], sweep: bool, do_profile: bool,
                replays: dict | None = None) -> dict:
    cfg = ControllerConfig.load(name)
    dt = 1.0 / cfg.rate
    out: dict = {"robot": name, "dt": dt, "notes": []}

    # 1. the pipeline: a warm-up replay (also records the reference), then `repeats` timed replays
    # (``replays``: part 1 done already, interleaved with other robots, by replay_pipelines)
    part1 = (replays or replay_pipelines([name], items, repeats))[name]
    warm, stage_times, deterministic = part1["warm"], part1["stage_times"], part1["deterministic"]
    segments = warm["segments"]
    out["stages"] = {k: stats_us(v) for k, v in stage_times.items()}
    out["fixed_workload"] = fixed_workload(out["stages"]["total"]["median"], len(stage_times["total"]))
    c = warm["counters"]
    out["replay"] = {"samples": c.samples, "ticks": len(warm["final_q"]), "tracking_ticks": sum(len(s.refs) for s in segments),
                     "segments": len(segments), "engagements": c.engagements, "holds": dict(c.holds),
                     "ik_fallbacks": c.ik_fallbacks, "replays_bit_identical": deterministic}
    fk = KinematicModel(cfg.model, cfg.limits)
    pipe_err = [float(np.linalg.norm(fk.fk(q)[0] - ref[0])) * 1e3 for s in segments for q, ref in zip(s.q, s.refs)]
    out["pipeline_pos_err_mm"] = stats_err(pipe_err)

    # 2. the IK steps on the recorded reference
    ours = OursIK(cfg, dt)
    # ours again with the feedback gain at its cap (1/dt), the anchors' dead-beat setting
    fast = OursIK(dataclasses.replace(cfg, ik=dataclasses.replace(cfg.ik, gain=1.0 / dt)), dt)
    fast.name = "ours (gain 1/dt)"
    runners = [ours, fast]
    g_eq = equivalent_gain(cfg, dt)
    libs = {"pink": PinkIK, "mink": MinkIK}
    gains: dict[str, float] = {}
    out["gain_sweep"] = {}
    out["gain_sweep_solver"] = solvers[0]
    for lib, cls in libs.items():
        if not available(lib):
            msg = f"{lib} not installed: pip install {'pin-pink' if lib == 'pink' else 'mink'}"
            print(f"[{name}] {msg}", flush=True)
            out["notes"].append(msg)
            continue
        try:
            # honest gain: the lowest median tracking error of a sweep (first backend; one run each)
            candidates = [g_eq if g is None else g for g in GAIN_SWEEP] if sweep else [1.0]
            res = {}
            for g in candidates:
                r = run_ik(cls(cfg, dt, fk, solvers[0], g), segments, fk)
                res[g] = {"pos_err_mm": stats_err(r["pos_err_mm"]), "rot_err_mrad": stats_err(r["rot_err_mrad"]),
                          "step_us": stats_us(r["times"]), "failures": r["failures"]}
            out["gain_sweep"][lib] = {f"{g:g}": v for g, v in res.items()}
            gains[lib] = min(res, key=lambda g: (res[g]["pos_err_mm"]["median"], res[g]["pos_err_mm"]["max"]))
            for solver in solvers:
                runners.append(cls(cfg, dt, fk, solver, gains[lib]))
        except Exception as exc:  # noqa: BLE001 - an anchor that cannot run must not stop ours
            msg = f"{lib} failed to set up: {type(exc).__name__}: {exc}"
            print(f"[{name}] {msg}", flush=True)
            out["notes"].append(msg)
    for rn in runners:  # untimed warm-up of each instance on the first segment
        run_ik(rn, segments[:1], fk)
    times = {i: [] for i in range(len(runners))}
    last = {}
    for _ in range(repeats):  # interleaved: each repeat runs every IK once, in the same order
        for i, rn in enumerate(runners):
            r = run_ik(rn, segments, fk)
            times[i].extend(r["times"])
            last[i] = r
    rows = []
    base = stats_us(times[0])
    for i, rn in enumerate(runners):
        st = stats_us(times[i])
        row = {"ik": rn.name, "solver": rn.settings["solver"], "settings": rn.settings, "step_us": st,
               "pos_err_mm": stats_err(last[i]["pos_err_mm"]), "rot_err_mrad": stats_err(last[i]["rot_err_mrad"]),
               "next_ref_pos_err_mm": stats_err(last[i]["next_ref_err_mm"]), "failures": last[i]["failures"], "median_ratio": st["median"] / base["median"],
               "p99_ratio": st["p99"] / base["p99"]}
        rows.append(row)
    out["ik"] = rows
    # distributions for the report's CDF panel: our IK step (and tick), the anchors' steps
    def sub(v):
        a = np.sort(np.asarray(v, float) * 1e6)
        return a[:: max(1, len(a) // 2000)].round(2).tolist()

    out["samples"] = {"ik_step_us": sub(times[0])}
    out["anchor_samples"] = {f"{rn.name} ({rn.settings['solver']})": sub(times[i])
                             for i, rn in enumerate(runners) if not rn.name.startswith("ours")}
    out["tick_samples_us"] = sub(stage_times["total"])
    # sanity: ours alone reproduces the pipeline's commands
    q_pipe = np.array([q for s in segments for q in s.q])
    out["ours_alone_vs_pipeline_max_dq_rad"] = float(np.abs(last[0]["q"] - q_pipe).max())
    try:
        out["breakdown_us"], out["proxsuite_iterations"] = breakdown(cfg, segments, dt)
    except Exception as exc:  # noqa: BLE001 - it uses DiffIK's internals, which may change
        out["breakdown_us"] = {}
        out["notes"].append(f"breakdown unavailable (DiffIK internals changed?): {type(exc).__name__}: {exc}")
    if do_profile:
        out["profile"] = profile_ours(cfg, segments, dt)
    return out


# ----------------------------------------------------------------------------- report
def fmt(s: dict) -> str:
    if not s["n"]:
        return "- (none)"
    return f"{s['median']:.1f} / {s['p99']:.1f} / {s['max']:.0f}"


def markdown(results: list[dict], machine: dict, args) -> str:
    L = ["### Our pipeline, per stage (tracking only) [us]", "",
         "| robot | stage | samples | median / p99 / max [us] |", "|---|---|---|---|"]
    labels = {"filter": "filter update (per phone sample)", "mapping": "mapping target (per sample / predicted missed frame)",
              "plan": "new target: ruckig plan (per sample, in the live loop's slack)",
              "prepare": "the coming tick's reference: sampling the plan (per tick, in the live loop's slack)",
              "trajectory": "trajectory in the tick (the prepared reference; one not prepared is sampled here)",
              "ik": "ik (QP build + solve + FK, per tick)",
              "qp": "qp (IKResult.solve_time: the certified minimum, else proxsuite update + solve + polish)",
              "total": "total tick",
              "total_plan_in_tick": "  of which: ticks that planned a missed frame's prediction themselves",
              "total_after_samples": "  of which: ticks right after new samples (filter and plan just ran, in the slack)",
              "total_other": "  of which: the other ticks"}
    for r in results:
        for k, lab in labels.items():
            s = r["stages"][k]
            L.append(f"| {r['robot']} | {lab} | {s['n']} | {fmt(s)} |")
    L.append("")
    for r in results:
        tot, fw = r["stages"]["total"], r.get("fixed_workload")
        if fw:
            L.append(f"- {r['robot']}: a fixed workload of the same median on this machine, as many runs: median / p99 "
                     f"{fw['median']:.1f} / {fw['p99']:.1f} us (p99 / median {fw['p99'] / fw['median']:.2f}); our tick: "
                     f"p99 / median {tot['p99'] / tot['median']:.2f}")
    L += ["", "### IK step on the same EE reference (solve + integrate) and tracking error", "",
          "| robot | IK | QP solver | frame gain | steps | step median / p99 / max [us] | x ours median | x ours p99 "
          "| pos err median / max [mm] | rot err median / max [mrad] | vs next tick's ref: pos err median / max [mm] "
          "| failures |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        for row in r["ik"]:
            st = row["settings"]
            is_ours = row["ik"].startswith("ours")
            gain = f"{st['gain_per_s']:g}/s + ff" if is_ours else f"{st['frame_task_gain']:g}"
            solver = "certified minimum, else proxsuite (warm)" if is_ours else row["solver"]
            pe, re_, nx = row["pos_err_mm"], row["rot_err_mrad"], row["next_ref_pos_err_mm"]
            L.append(f"| {r['robot']} | {row['ik']} | {solver} | {gain} | {row['step_us']['n']} | {fmt(row['step_us'])} "
                     f"| {row['median_ratio']:.2f} | {row['p99_ratio']:.2f} | {pe['median']:.3f} / {pe['max']:.3f} "
                     f"| {re_['median']:.3f} / {re_['max']:.3f} | {nx['median']:.3f} / {nx['max']:.3f} "
                     f"| {row['failures']} |")
    sweep_lines = []
    for r in results:
        for lib, res in r["gain_sweep"].items():
            cells = "; ".join(f"{g}: {v['pos_err_mm']['median']:.3f} / {v['pos_err_mm']['max']:.3f} mm, "
                              f"{v['step_us']['median']:.0f} us" for g, v in res.items())
            sweep_lines.append(f"- {r['robot']} {lib} ({r['gain_sweep_solver']}): "
                               f"gain -> pos err median / max, step median: {cells}")
    if sweep_lines:
        L += ["", "Frame-task gain sweep of the anchors (the lowest median error is used above):", ""] + sweep_lines
    L += ["", "### Our IK step broken down (median / p99 [us] per tick)", "", "| robot | part | median / p99 [us] |",
          "|---|---|---|"]
    for r in results:
        for k, s in r["breakdown_us"].items():
            L.append(f"| {r['robot']} | {k} | {s['median']:.1f} / {s['p99']:.1f} |")
    L.append("")
    for r in results:
        if "proxsuite_iterations" in r:
            it = r["proxsuite_iterations"]
            qps = max(it["qps"], 1)
            L.append(f"- {r['robot']}: of {it['qps']} QPs, solved by their free minimum (no constraint binds) "
                     f"{100 * it.get('free', 0) / qps:.1f} %, on the binding rows guessed and certified "
                     f"{100 * it.get('active_set', 0) / qps:.1f} %, by proxsuite {it['solves']} "
                     f"({100 * it['solves'] / qps:.2f} %), iterations per solve median / p99 / max "
                     f"{it['median']:g} / {it['p99']:g} / {it['max']}")
    for r in results:
        rp = r["replay"]
        L.append(f"- {r['robot']}: {rp['samples']} samples, {rp['ticks']} ticks ({rp['tracking_ticks']} tracking in "
                 f"{rp['segments']} segments) per replay; replays bit-identical: {rp['replays_bit_identical']}; "
                 f"pipeline tracking error median / max {r['pipeline_pos_err_mm']['median']:.3f} / "
                 f"{r['pipeline_pos_err_mm']['max']:.3f} mm; ours alone vs pipeline max |dq| "
                 f"{r['ours_alone_vs_pipeline_max_dq_rad']:.1e} rad")
        for n in r["notes"]:
            L.append(f"- {r['robot']}: {n}")
    pk = machine["packages"]
    L += ["", f"{args.repeats} timed repeats after a warm-up (replay; IK on the first segment), gc collected before each run (enabled during it); "
              "ratios against ours in the same run, interleaved.", "",
          f"machine: {machine['cores']} cores ({machine['cpu']}), Python {machine['python']}, load average "
          f"{machine['loadavg_start'][0]:.2f} at start / {machine['loadavg_end'][0]:.2f} at end; "
          + ", ".join(f"{p} {v}" for p, v in pk.items() if v)
          + "".join(f"; {lib} not installed" for lib, ok in machine["importable"].items() if not ok)]
    return "\n".join(L) + "\n"


# ----------------------------------------------------------------------------- teledex-rt bench
def run(quick: bool = False) -> dict:
    """The suite for ``teledex-rt bench``: table, headline figures, ratios (ours / pink, ours / mink)."""
    import types

    logging.getLogger("teledex_rt").setLevel(logging.ERROR)
    repeats = 1 if quick else 3
    solvers = ("daqp",) if quick else ("daqp", "proxqp")
    items = list(read_trace(bundled_trace(), events=True))
    robots = ("xarm7", "panda") if quick else ("xarm7", "panda", "so100")
    replays = replay_pipelines(list(robots), items, repeats)
    results = [bench_robot(name, items, repeats, solvers, sweep=not quick, do_profile=False, replays=replays)
               for name in robots]
    machine = machine_info()
    machine["loadavg_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    machine["wall_s"] = 0.0
    md = markdown(results, machine, types.SimpleNamespace(quick=quick, repeats=repeats, solvers=",".join(solvers)))
    headline, ratios = {}, {}
    for r in results:
        tick = r["stages"]["total"]
        headline[f"arm_{r['robot']}_tick_median_us"] = tick["median"]
        headline[f"arm_{r['robot']}_tick_p99_us"] = tick["p99"]
        for row in r["ik"][2:]:  # rows 0, 1 are ours
            lib = row["ik"].split()[0]
            ratios[f"arm_{r['robot']}_ik_step_median_ours_over_{lib}_{row['solver']}"] = 1.0 / row["median_ratio"]
            if row["solver"] == "daqp":
                headline[f"arm_{r['robot']}_ik_step_{lib}_over_ours"] = row["median_ratio"]
    return {"suite": "arm", "config": {"trace": "bundled demo trace", "robots": ", ".join(robots), "filter": "default",
                                      "rate_hz": 500, "repeats": repeats,
                                      "anchors": "pink, mink (" + ", ".join(solvers) + ")"},
            "results": results, "table": md, "headline": headline, "ratios": ratios}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one repeat, one QP backend for the anchors (CI, < 60 s)")
    ap.add_argument("--json", default=str(RESULTS / "arm.json"),
                    help="write the results here (and the markdown table next to it, .md); default %(default)s")
    ap.add_argument("--robots", default="xarm7,panda", help="controller files, comma-separated (%(default)s)")
    ap.add_argument("--repeats", type=int, default=None, help="timed repeats (default 3, --quick 1)")
    ap.add_argument("--solvers", default="daqp,proxqp", help="QP backends of pink and mink (%(default)s)")
    ap.add_argument("--profile", action="store_true", help="also print a cProfile of our IK step")
    args = ap.parse_args()
    args.repeats = args.repeats or (1 if args.quick else 3)
    logging.getLogger("teledex_rt").setLevel(logging.ERROR)  # the trace's relocalisation jump logs warnings
    solvers = tuple(s for s in args.solvers.split(",") if s)
    if args.quick:
        solvers = solvers[:1]
    machine = machine_info()
    for lib, pkg in (("pink", "pin-pink"), ("mink", "mink")):
        if not available(lib):
            print(f"{lib} not installed: pip install {pkg} (our part runs without it)", flush=True)
    items = list(read_trace(bundled_trace(), events=True))
    t_start = time.perf_counter()
    names = [s for s in args.robots.split(",") if s]
    replays = replay_pipelines(names, items, args.repeats)
    results = [bench_robot(name, items, args.repeats, solvers, sweep=True, do_profile=args.profile, replays=replays)
               for name in names]
    machine["loadavg_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    machine["wall_s"] = time.perf_counter() - t_start
    md = markdown(results, machine, args)
    print(md)
    if args.profile:
        for r in results:
            print(f"--- cProfile of our IK step, {r['robot']} ---\n{r['profile']}")
    path = Path(args.json)
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {"machine": machine, "args": {"quick": args.quick, "repeats": args.repeats, "solvers": list(solvers)},
           "results": results}
    with open(path, "w", encoding="utf-8") as f:
        json.dump(doc, f, indent=2)
    with open(path.with_suffix(".md"), "w", encoding="utf-8") as f:
        f.write(md)
    print(f"wrote {path} and {path.with_suffix('.md')} ({machine['wall_s']:.0f} s)")


if __name__ == "__main__":
    main()
