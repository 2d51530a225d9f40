"""The MuJoCo robot layer on the real example-robot-data arms (xarm7, panda, so100).

Tolerances (physics, not timing): the position servos are PD without integral
action, so under gravity a joint settles ``tau_gravity / kp`` off its target
(xarm7 ~0.006 rad, panda ~0.005 rad, so100 ~0.008 rad with the gains below).
Hence: holding home for 1 s of sim stays within HOLD_TOL = 0.01 rad, with
|dq| < 0.01 rad/s; a 0.2 rad step on two joints is within STEP_TOL = 0.02 rad
after 0.5 s of sim.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from PIL import Image  # noqa: E402

from teledex_rt.errors import ConfigError, TeledexError  # noqa: E402
from teledex_rt.models import ModelError, robots_dir  # noqa: E402
from teledex_rt.robot import Command, MujocoRobot, Robot, RobotError, RobotState, build_scene  # noqa: E402
from teledex_rt.robot.mujoco_scene import HOME_KEY, SCENE_CAMERA, TARGET_BODY  # noqa: E402

HOLD_TOL = 0.01  # [rad]
STEP_TOL = 0.02  # [rad]
CONTROL_DT = 0.002  # [s], 500 Hz = one physics step of MuJoCo's default timestep

ROBOTS = {
    "xarm7": dict(
        source="erd:xarm_description/urdf/xarm7.urdf",
        joints=[f"joint{i}" for i in range(1, 8)],
        home=[0.0, -0.247, 0.0, 0.909, 0.0, 1.156, 0.0],
        gains=dict(kp=2000.0, kv=100.0, armature=0.1),
        tip="link_eef",
    ),
    "panda": dict(
        source="erd:panda_description/urdf/panda.urdf",
        joints=[f"panda_joint{i}" for i in range(1, 8)],
        home=[0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],
        gains=dict(kp=4500.0, kv=300.0, armature=0.1),
        tip="panda_hand_tcp",
    ),
    "so100": dict(
        source="erd:so_arm_description/urdf/so100.urdf",
        joints=["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll"],
        home=[0.0, 1.0, -1.5, 0.5, 0.0],
        gains=dict(kp=50.0, kv=2.0, armature=0.01),
        tip="gripper",
    ),
}


@pytest.fixture(scope="module")
def scenes() -> dict:
    return {name: build_scene(c["source"], c["joints"], c["home"], **c["gains"]) for name, c in ROBOTS.items()}


def make_robot(scenes, name: str) -> MujocoRobot:
    return MujocoRobot(scenes[name], ROBOTS[name]["joints"], CONTROL_DT)


def run(robot: Robot, q, seconds: float) -> list[RobotState]:
    states = []
    for _ in range(round(seconds / CONTROL_DT)):
        robot.send_command(q)
        states.append(robot.read_state())
    return states


@pytest.mark.parametrize("name", list(ROBOTS))
def test_scene_has_the_additions(scenes, name):
    m, c = scenes[name], ROBOTS[name]
    for j in c["joints"]:
        a = m.actuator(f"pos_{j}")
        jid = m.joint(j).id
        assert m.actuator_trnid[a.id, 0] == jid
        assert np.allclose(m.actuator_ctrlrange[a.id], m.jnt_range[jid])
        assert m.actuator(f"vel_{j}").gainprm[0] == c["gains"]["kv"]
        assert m.dof_armature[m.jnt_dofadr[jid]] == c["gains"]["armature"]
    assert m.body(TARGET_BODY).mocapid[0] >= 0
    for g in ("target_sphere", "target_x", "target_y", "target_z"):
        assert m.geom(g).contype == 0 and m.geom(g).conaffinity == 0
    assert m.geom("floor").type == mujoco.mjtGeom.mjGEOM_PLANE
    assert m.camera(SCENE_CAMERA).id >= 0
    assert m.nlight >= 2
    assert np.allclose(m.opt.gravity, [0, 0, -9.81])
    key = m.key(HOME_KEY)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, key.id)
    q = [d.qpos[m.jnt_qposadr[m.joint(j).id]] for j in c["joints"]]
    assert np.allclose(q, c["home"])
    # the base is welded to the world: no free joint
    assert mujoco.mjtJoint.mjJNT_FREE not in set(m.jnt_type.tolist())


def test_joints_not_commanded_are_held(scenes):
    m = scenes["panda"]
    assert m.actuator("hold_panda_finger_joint1").id >= 0 and m.actuator("hold_panda_finger_joint2").id >= 0
    assert scenes["so100"].actuator("hold_gripper").id >= 0
    robot = make_robot(scenes, "panda")
    robot.connect()
    run(robot, ROBOTS["panda"]["home"], 0.5)
    fingers = [robot.data.qpos[m.jnt_qposadr[m.joint(f"panda_finger_joint{i}").id]] for i in (1, 2)]
    assert np.abs(fingers).max() < 1e-3  # [m]
    robot.disconnect()


@pytest.mark.parametrize("name", list(ROBOTS))
def test_holds_home_under_gravity(scenes, name):
    robot = make_robot(scenes, name)
    robot.connect()
    home = np.array(ROBOTS[name]["home"])
    states = run(robot, home, 1.0)
    last = states[-1]
    assert last.t == pytest.approx(1.0)
    assert np.abs(last.q - home).max() < HOLD_TOL
    assert np.abs(last.dq).max() < 0.01
    assert max(np.abs(s.q - home).max() for s in states) < HOLD_TOL
    robot.disconnect()


@pytest.mark.parametrize("name", list(ROBOTS))
def test_tracks_a_joint_step(scenes, name):
    robot = make_robot(scenes, name)
    robot.connect()
    home = np.array(ROBOTS[name]["home"])
    run(robot, home, 0.2)
    goal = home.copy()
    goal[1] += 0.2
    goal[3] -= 0.2
    err0 = np.abs(robot.read_state().q - goal).max()
    states = run(robot, goal, 0.5)
    errs = [np.abs(s.q - goal).max() for s in states]
    assert err0 > 0.19
    assert errs[-1] < STEP_TOL
    assert errs[len(errs) // 2] < err0  # shrinking, not oscillating away
    robot.disconnect()


@pytest.mark.parametrize("name", list(ROBOTS))
def test_velocity_reference_removes_the_lag(scenes, name):
    """A 1 Hz, 0.2 rad sine on every joint: with dq the servo follows it closely, without dq it lags."""
    robot = make_robot(scenes, name)
    home = np.array(ROBOTS[name]["home"])
    worst = {}
    for feedforward in (False, True):
        robot.connect()
        errs = []
        for k in range(1, 501):
            w = 2 * np.pi * 1.0
            q = home + 0.2 * np.sin(w * k * CONTROL_DT)
            dq = np.full(robot.n, 0.2 * w * np.cos(w * k * CONTROL_DT))
            robot.send_command(q, dq if feedforward else None)
            if k > 100:
                errs.append(np.abs(robot.read_state().q - q).max())
        worst[feedforward] = max(errs)
        robot.disconnect()
    assert worst[True] < STEP_TOL
    assert worst[True] < 0.5 * worst[False]


@pytest.mark.parametrize("name", list(ROBOTS))
def test_clamps_to_the_limits(scenes, name):
    robot = make_robot(scenes, name)
    m = scenes[name]
    robot.connect()
    home = np.array(ROBOTS[name]["home"])
    ok = robot.send_command(home)
    assert not ok.clamped and np.array_equal(ok.q, home)
    q = home.copy()
    q[1] = robot.upper[1] + 0.5
    q[2] = robot.lower[2] - 10.0
    cmd = robot.send_command(q, dq=np.full(robot.n, 0.1))
    assert cmd.clamped and not cmd.held
    assert cmd.q[1] == robot.upper[1] and cmd.q[2] == robot.lower[2]
    assert np.array_equal(cmd.q[[0, 3]], home[[0, 3]])
    assert cmd.dq[1] == 0.0 and cmd.dq[2] == 0.0 and cmd.dq[0] == 0.1  # no push into a limit
    ctrl = [robot.data.ctrl[m.actuator(f"pos_{j}").id] for j in robot.joint_names]
    assert np.array_equal(ctrl, cmd.q)
    assert robot.last_command is cmd
    robot.disconnect()


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_command_holds_the_last_one(scenes, bad):
    robot = make_robot(scenes, "xarm7")
    m = scenes["xarm7"]
    robot.connect()
    q1 = np.array(ROBOTS["xarm7"]["home"])
    q1[0] += 0.1
    robot.send_command(q1)
    q = q1.copy()
    q[2] = bad
    for dq in (None, np.zeros(7)):
        cmd = robot.send_command(q, dq)
        assert cmd.held and cmd.clamped
        assert np.array_equal(cmd.q, q1) and np.array_equal(cmd.dq, np.zeros(7))
        assert np.isfinite(robot.data.ctrl).all()
        assert np.array_equal([robot.data.ctrl[m.actuator(f"pos_{j}").id] for j in robot.joint_names], q1)
    dq = np.zeros(7)
    dq[5] = np.nan
    cmd = robot.send_command(q1 + 0.05, dq)  # a NaN velocity is refused too
    assert cmd.held and np.array_equal(cmd.q, q1)
    assert np.isfinite(robot.data.ctrl).all() and np.isfinite(robot.data.qpos).all()
    robot.disconnect()


def test_non_finite_first_command_holds_the_connect_pose(scenes):
    robot = make_robot(scenes, "so100")
    robot.connect()
    cmd = robot.send_command(np.full(5, np.nan))
    assert cmd.held and np.allclose(cmd.q, ROBOTS["so100"]["home"])
    assert np.isfinite(robot.data.ctrl).all()
    robot.disconnect()


def test_not_connected(scenes):
    robot = make_robot(scenes, "xarm7")
    assert not robot.is_connected
    with pytest.raises(RobotError, match=r"connect\(\)"):
        robot.read_state()
    with pytest.raises(RobotError, match=r"connect\(\)"):
        robot.send_command(ROBOTS["xarm7"]["home"])
    with pytest.raises(RobotError, match=r"connect\(\)"):
        robot.render()
    assert issubclass(RobotError, TeledexError)
    robot.disconnect()  # a no-op
    with robot:
        assert robot.is_connected
        with pytest.raises(RobotError, match=r"disconnect\(\)"):
            robot.connect()
    assert not robot.is_connected and robot.data is None
    with pytest.raises(RobotError, match=r"connect\(\)"):
        robot.read_state()


def test_state_and_command_are_read_only(scenes):
    robot = make_robot(scenes, "xarm7")
    robot.connect()
    st = robot.read_state()
    cmd = robot.send_command(ROBOTS["xarm7"]["home"])
    for a in (st.q, st.dq, cmd.q, cmd.dq, robot.lower, robot.upper):
        with pytest.raises(ValueError):
            a[0] = 1.0
    before = st.q.copy()
    run(robot, np.array(ROBOTS["xarm7"]["home"]) + 0.1, 0.05)
    assert np.array_equal(st.q, before)  # a state is a copy, not a view of MjData
    assert isinstance(cmd, Command) and robot.joint_names == tuple(ROBOTS["xarm7"]["joints"])
    robot.disconnect()


def test_bad_arguments(scenes):
    m = scenes["xarm7"]
    joints = ROBOTS["xarm7"]["joints"]
    with pytest.raises(ConfigError, match="control_dt"):
        MujocoRobot(m, joints, 0.003)
    with pytest.raises(ConfigError, match="control_dt"):
        MujocoRobot(m, joints, 0.0)
    with pytest.raises(ConfigError, match="joint1"):
        MujocoRobot(m, ["nope"], 0.002)
    with pytest.raises(ConfigError, match="lower"):
        MujocoRobot(m, joints, 0.002, lower=np.full(7, -100.0))
    assert MujocoRobot(m, joints, 0.01).substeps == 5
    robot = MujocoRobot(m, joints, 0.002)
    robot.connect()
    with pytest.raises(ConfigError, match="send_command.q"):
        robot.send_command([0.0, 1.0])
    with pytest.raises(ConfigError, match="render.camera"):
        robot.render(camera="nope")
    with pytest.raises(ConfigError, match="ee_position"):
        robot.ee_position("nope")
    robot.disconnect()
    src = ROBOTS["so100"]["source"]
    so = ROBOTS["so100"]
    with pytest.raises(ConfigError, match="kp"):
        build_scene(src, so["joints"], so["home"], kp=-1.0, kv=1.0)
    with pytest.raises(ConfigError, match="home_q"):
        build_scene(src, so["joints"], so["home"][:2], kp=10.0, kv=1.0)
    with pytest.raises(ConfigError, match="shoulder_pan"):
        build_scene(src, ["shoulder_pan", "elbow"], [0.0, 0.0], kp=10.0, kv=1.0)


def test_model_errors(tmp_path):
    bad = tmp_path / "broken.urdf"
    bad.write_text('<robot name="x"><link name="a"><visual><geometry><mesh filename="gone.stl"/>'
                   "</geometry></visual></link></robot>")
    with pytest.raises(ModelError, match=r"broken\.urdf.*MuJoCo says.*gone\.stl"):
        build_scene(str(bad), ["j"], [0.0], kp=1.0, kv=1.0)
    trunc = tmp_path / "trunc.xml"
    trunc.write_text("<mujoco><worldbody>")
    with pytest.raises(ModelError, match=r"trunc\.xml"):
        build_scene(str(trunc), ["j"], [0.0], kp=1.0, kv=1.0)
    with pytest.raises(ModelError, match="not found"):
        build_scene(str(tmp_path / "missing.urdf"), ["j"], [0.0], kp=1.0, kv=1.0)


def test_mjcf_and_user_urdf(tmp_path):
    mjcf = tmp_path / "arm.xml"
    mjcf.write_text("""<mujoco model="two_link"><compiler angle="degree"/>
      <worldbody><body name="l1" pos="0 0 0.05"><joint name="j1" axis="0 0 1" range="-90 90"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.03"/>
        <body name="l2" pos="0 0 0.3"><joint name="j2" axis="0 1 0" range="-120 120"/>
          <geom type="capsule" fromto="0 0 0 0.25 0 0" size="0.025"/><site name="tip" pos="0.25 0 0"/>
      </body></body></worldbody>
      <actuator><motor name="old" joint="j1"/></actuator></mujoco>""")
    m = build_scene(str(mjcf), ["j1", "j2"], [0.3, -0.5], kp=40.0, kv=2.0, armature=0.02)
    assert [m.actuator(i).name for i in range(m.nu)] == ["pos_j1", "vel_j1", "pos_j2", "vel_j2"]
    assert np.allclose(m.actuator_ctrlrange[0], np.radians([-90, 90]))
    with MujocoRobot(m, ["j1", "j2"], 0.004) as robot:
        assert np.allclose(robot.upper, np.radians([90, 120]))
        run(robot, [0.3, -0.2], 1.0)
        assert np.abs(robot.read_state().q - [0.3, -0.2]).max() < 0.02
        tip = robot.ee_position("tip")
        assert tip.shape == (3,) and np.isfinite(tip).all()
    # a user URDF: a relative STL path, a .dae that has no STL (dropped), effort limits kept
    src = os.path.join(robots_dir(), "so_arm_description", "meshes", "so100", "Moving_Jaw.stl")
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "jaw.stl").write_bytes(open(src, "rb").read())
    urdf = tmp_path / "user.urdf"
    urdf.write_text("""<robot name="user">
      <link name="base"><visual><geometry><box size="0.1 0.1 0.04"/></geometry></visual></link>
      <link name="arm"><inertial><mass value="0.2"/>
          <inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
        <visual><geometry><mesh filename="meshes/jaw.stl"/></geometry></visual>
        <visual><geometry><mesh filename="meshes/fancy.dae"/></geometry></visual></link>
      <joint name="j" type="revolute"><parent link="base"/><child link="arm"/><origin xyz="0 0 0.04"/>
        <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="3" velocity="1"/></joint></robot>""")
    m2 = build_scene(str(urdf), ["j"], [0.5], kp=5.0, kv=0.2, armature=0.01)
    arm = m2.body("arm").id
    assert [m2.geom_type[g] for g in range(m2.ngeom) if m2.geom_bodyid[g] == arm] == [mujoco.mjtGeom.mjGEOM_MESH]
    assert np.allclose(m2.jnt_actfrcrange[m2.joint("j").id], [-3, 3])
    with MujocoRobot(m2, ["j"], 0.002) as robot:
        assert robot.read_state().q[0] == pytest.approx(0.5)


def test_target_marker_and_tip(scenes):
    for name in ROBOTS:
        robot = make_robot(scenes, name)
        robot.connect()
        m = scenes[name]
        mid = m.body(TARGET_BODY).mocapid[0]
        tip = robot.ee_position(ROBOTS[name]["tip"])
        assert np.allclose(robot.data.mocap_pos[mid], tip, atol=1e-9)  # the marker starts at the tip
        robot.set_target(tip + [0.0, 0.0, 0.05], [0.0, 0.0, 0.0, 2.0])
        assert np.allclose(robot.data.mocap_pos[mid], tip + [0.0, 0.0, 0.05])
        assert np.allclose(robot.data.mocap_quat[mid], [0, 0, 0, 1])
        with pytest.raises(ConfigError):
            robot.set_target([np.nan, 0.0, 0.0])
        robot.disconnect()


@pytest.mark.parametrize("name", list(ROBOTS))
def test_render(scenes, name):
    robot = make_robot(scenes, name)
    robot.connect()
    run(robot, ROBOTS[name]["home"], 0.1)
    img = robot.render()
    assert img.shape == (480, 640, 3) and img.dtype == np.uint8
    assert img.std() > 15.0  # not blank
    assert img.mean() > 40.0  # lit, not black
    Image.fromarray(img).save(f"/tmp/robot_{name}.png")
    # the camera frames the robot: its geoms cover a fair part of the picture and touch no border
    m = scenes[name]
    with mujoco.Renderer(m, 120, 160) as seg:
        seg.enable_segmentation_rendering()
        seg.update_scene(robot.data, camera=SCENE_CAMERA)
        ids, types = seg.render()[..., 0], seg.render()[..., 1]
    robot_geoms = {g for g in range(m.ngeom) if m.geom_bodyid[g] != 0 and m.body_mocapid[m.geom_bodyid[g]] < 0}
    mask = (types == int(mujoco.mjtObj.mjOBJ_GEOM)) & np.isin(ids, list(robot_geoms))
    assert 0.05 < mask.mean() < 0.6
    assert not (mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())
    small = robot.render(width=160, height=120)
    assert small.shape == (120, 160, 3)
    robot.disconnect()
    assert robot._renderer is None
