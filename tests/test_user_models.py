"""Any user URDF or MJCF by path works like the bundled robots."""

import numpy as np

from teledex_rt.config import ControllerConfig
from teledex_rt.loop import replay
from teledex_rt.models import find_model
from teledex_rt.pipeline import Pipeline, Status
from teledex_rt.sim import sim_robot

from test_pipeline import build_stream, check_every_tick

ARM_MJCF = """
<mujoco model="three_link">
  <compiler angle="degree"/>
  <worldbody>
    <body name="base">
      <geom type="cylinder" size="0.05 0.05" pos="0 0 0.05"/>
      <body name="l1" pos="0 0 0.1">
        <joint name="j1" type="hinge" axis="0 0 1" range="-170 170"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.03" mass="1"/>
        <body name="l2" pos="0 0 0.3">
          <joint name="j2" type="hinge" axis="0 1 0" range="-100 100"/>
          <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.025" mass="0.8"/>
          <body name="l3" pos="0.3 0 0">
            <joint name="j3" type="hinge" axis="0 1 0" range="-140 140"/>
            <geom type="capsule" fromto="0 0 0 0.25 0 0" size="0.02" mass="0.5"/>
            <site name="tip" pos="0.25 0 0"/>
            <body name="tool" pos="0.25 0 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""



def test_user_urdf_by_path(tmp_path):
    urdf = find_model("erd:xarm_description/urdf/xarm7.urdf")
    text = open(ControllerConfig.load("xarm7").path).read().replace(
        'source = "erd:xarm_description/urdf/xarm7.urdf"', f'source = "{urdf}"')
    p = tmp_path / "my_arm.toml"
    p.write_text(text)
    pipe = Pipeline(ControllerConfig.load(str(p)))
    check_every_tick(pipe, build_stream([("reach", 0.6, [0.0, 0.1, 0.0])]))


def test_user_mjcf_in_degrees_drives_pipeline_and_mujoco(tmp_path):
    (tmp_path / "arm.xml").write_text(ARM_MJCF)
    (tmp_path / "arm.toml").write_text("""
name = "three_link"
[model]
source = "arm.xml"            # relative to this file
ee_frame = "tool"
joints = ["j1", "j2", "j3"]
home = [0.0, -0.3, 1.0]        # EE at (0.48, 0, 0.33) m
[limits]
velocity = 2.0
acceleration = 10.0
[workspace]
min = [0.05, -0.4, 0.05]
max = [0.6, 0.4, 0.7]
[ik]
orientation_weight = 0.0      # 3 DoF: position only
[mapping]
alignment_rpy = [1.57079633, 0.0, -1.57079633]   # phone up -> base +z
[sim]
kp = 400.0
kv = 20.0
armature = 0.05
""")
    cfg = ControllerConfig.load(str(tmp_path / "arm.toml"))
    pipe = Pipeline(cfg)
    # MJCF ranges are in degrees: Pinocchio must read them as radians
    np.testing.assert_allclose(pipe.model.upper, np.radians([170, 100, 140]) - cfg.limits.margin)
    robot = sim_robot(cfg, pipe.dt)
    items = build_stream([("still", 0.2, None), ("reach", 0.8, [0.0, 0.08, 0.0]), ("still", 0.3, None)])
    ticks = list(replay(items, pipe, robot=robot, tail=0.1))
    tracking = [k for k in ticks if k.status == Status.TRACKING]
    assert tracking and tracking[-1].ee_pos[2] - tracking[0].ee_pos[2] > 0.07  # phone up -> arm up
    assert np.abs(robot.read_state().q - ticks[-1].q).max() < 0.05  # MuJoCo follows the command
    robot.disconnect()
