"""Your own robot in ten minutes: `robot new` writes a controller that runs for robots with no shipped
config (one with continuous joints), and `robot check` names a model's problems."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from teledex_rt.config import ControllerConfig
from teledex_rt.link.phone import app_frame
from teledex_rt.link.synth import write_trace
from teledex_rt.pipeline import Pipeline

CLI = [sys.executable, "-m", "teledex_rt.cli"]
ENV = dict(os.environ, MUJOCO_GL="egl")


def run(*args, **kw):
    return subprocess.run(CLI + list(args), capture_output=True, text=True, timeout=300, env=ENV, **kw)


@pytest.mark.parametrize("model", ["erd:kinova_description/robots/kinova.urdf",  # 3 continuous joints
                                   "erd:ur_description/urdf/ur5_robot.urdf",
                                   # a humanoid's arm: its root is the pelvis, its legs would stand in the floor
                                   "erd:talos_data/robots/talos_full_v2.urdf --ee arm_left_7_link"])
def test_robot_new_writes_a_controller_that_follows_the_phone_within_its_limits(model, tmp_path):
    out = tmp_path / "mine.toml"
    r = run("robot", "new", *model.split(), "--out", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    assert "MuJoCo loads it and holds home" in r.stdout and "contacts at home" not in r.stdout, r.stdout
    cfg = ControllerConfig.load(out)
    pipe = Pipeline(cfg)
    lo, hi = pipe.model.lower, pipe.model.upper
    trace, ticks = tmp_path / "t.jsonl", tmp_path / "ticks.jsonl"
    R = np.eye(3)
    frames = [(k / 60, app_frame(R, [0, 0.03 * min(1.0, max(0, k - 30) / 60), 0], button=k >= 15)) for k in range(330)]
    write_trace(frames, trace)
    r = run("replay", str(trace), "--robot", str(out), "--out", str(ticks))
    assert r.returncode == 0, r.stdout + r.stderr
    rows = [json.loads(x) for x in ticks.read_text().splitlines()]
    q = np.array([x["q"] for x in rows])
    assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9)  # every tick inside the limits
    ee = np.array([x["ee_pos"] for x in rows])
    w = cfg.workspace
    assert np.all(ee >= np.asarray(w.min) - 1e-3) and np.all(ee <= np.asarray(w.max) + 1e-3)
    k = [x["status"] for x in rows].index("tracking")
    up = ee[-1] - ee[k]
    assert abs(up[2] - 0.03) < 0.004 and np.linalg.norm(up[:2]) < 0.004, up  # phone up 3 cm -> EE up 3 cm
    assert not (tmp_path / "mine.toml.tmp").exists()
    r = run("robot", "new", *model.split(), "--out", str(out))  # never over an existing file
    assert r.returncode == 2 and "never overwritten" in r.stderr and len(r.stderr.strip().splitlines()) == 1


URDF = """<robot name="toy">
  <link name="base"><visual><geometry><box size="0.1 0.1 0.1"/></geometry></visual>
    <collision><geometry><box size="0.1 0.1 0.1"/></geometry></collision>
    <inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="l1"><collision><origin xyz="0.2 0 -0.1"/><geometry><box size="0.1 0.1 0.1"/></geometry></collision>
    <inertial><origin xyz="0 0 0.15"/><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="l2"><inertial><origin xyz="0.15 0 0"/><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="l3"><inertial><origin xyz="0.15 0 0"/><mass value="0.5"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="tool"/>
  <joint name="yaw" type="continuous"><parent link="base"/><child link="l1"/><origin xyz="0 0 0.1"/><axis xyz="0 0 1"/></joint>
  <joint name="shoulder" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.3"/><axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.5" effort="50" velocity="0"/></joint>
  <joint name="elbow" type="revolute"><parent link="l2"/><child link="l3"/><origin xyz="0.3 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.5" upper="2.5" effort="50" velocity="2"/><mimic joint="ghost"/></joint>
  <joint name="tip" type="fixed"><parent link="l3"/><child link="tool"/><origin xyz="0.3 0 0"/></joint>
</robot>
"""


def test_robot_check_names_the_models_problems(tmp_path):
    path = tmp_path / "toy.urdf"
    path.write_text(URDF)
    r = run("robot", "check", str(path))
    out = r.stdout
    assert "3 controlled joints from base to tool" in out, out + r.stderr
    assert "joint yaw is continuous: taken as revolute within +-2 pi (it states no range)" in out
    assert "joint yaw has no velocity limit in the model" in out and "joint shoulder has no velocity limit" in out
    assert "elbow mimics 'ghost', which the URDF does not have" in out
    assert "robot is 0.06 m below its root at home" in out  # a box of l1 hangs under the root: the floor goes lower
    assert "EE frame: tool" in out
    assert r.returncode == 0  # warnings only: the proposed controller runs
    r = run("robot", "check", str(path), "--ee", "nosuch")
    assert r.returncode == 2 and "--ee = 'nosuch'" in r.stderr and "a link or frame of the model" in r.stderr


MJCF = """<mujoco model="toy2">
  <worldbody>
    <body name="base"><geom type="box" size="0.05 0.05 0.05" pos="0 0 0.05"/>
      <body name="l1" pos="0 0 0.1"><joint name="j1" type="hinge" axis="0 0 1" range="-3 3"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.03"/>
        <body name="l2" pos="0 0 0.3"><joint name="j2" type="hinge" axis="0 1 0" range="-2 2"/>
          <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03"/>
          <body name="l3" pos="0.3 0 0"><joint name="j3" type="hinge" axis="0 1 0" range="-2.5 2.5"/>
            <geom type="box" size="0.04 0.04 0.04" pos="-0.25 0 -0.22"/>
            <body name="tool" pos="0.2 0 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def test_robot_check_reports_an_mjcfs_self_collisions_at_home(tmp_path):
    """An MJCF keeps its own collision setup: a link's box inside another link at home is named."""
    path = tmp_path / "toy2.xml"
    path.write_text(MJCF)
    r = run("robot", "check", str(path), "--ee", "tool")
    line = next((x for x in r.stdout.splitlines() if "MuJoCo contacts at home" in x), "")
    assert "l1-l3" in line, r.stdout + r.stderr  # l3's box sits in l1's capsule


def test_robot_check_repairs_inertias_mujoco_rejects():
    """Tiago's URDF has inertias with non-positive eigenvalues: MuJoCo refused the model; the scene repairs
    them, names the links, and loads."""
    r = run("robot", "check", "erd:tiago_description/robots/tiago.urdf", "--ee", "arm_7_link")
    assert "repaired for the scene: base_antenna_left_link" in r.stdout, r.stdout + r.stderr
    assert "MuJoCo loads it and holds home" in r.stdout and "cannot load" not in r.stdout


def test_robot_check_refuses_a_floating_root(tmp_path):
    """An MJCF whose base has a free joint is not a fixed-base arm: an error, exit 1."""
    path = tmp_path / "floating.xml"
    path.write_text(MJCF.replace('<body name="base">', '<body name="base"><freejoint name="float"/>'))
    r = run("robot", "check", str(path), "--ee", "tool")
    assert r.returncode == 1 and "joint float is a floating root (JointModelFreeFlyer)" in r.stdout, r.stdout + r.stderr
