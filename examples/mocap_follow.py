"""A MuJoCo mocap body follows the phone: a `teledex` script, moved over by one import.

The only line that differs from the script written for the `teledex` package is
the import. Run it, scan the QR code with the TeleDex app, and move the phone:

    python examples/mocap_follow.py            # viewer if there is a display
    python examples/mocap_follow.py --headless --seconds 10
"""

import argparse
import os
import time

import numpy as np

import teledex_rt as teledex  # was: import teledex

XML = """
<mujoco>
  <worldbody>
    <light pos="0 0 3"/>
    <geom type="plane" size="1 1 0.1" rgba=".8 .8 .8 1"/>
    <body name="eef_target" mocap="true" pos="0 0 0.5">
      <geom type="box" size="0.035 0.075 0.005" rgba=".2 .5 .9 1" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>
"""


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--port", type=int, default=8888)
    ap.add_argument("--seconds", type=float, default=0.0, help="stop after this long (0: until closed)")
    ap.add_argument("--headless", action="store_true", help="no viewer window")
    args = ap.parse_args()

    import mujoco

    model = mujoco.MjModel.from_xml_string(XML)
    data = mujoco.MjData(model)

    session = teledex.Session(port=args.port)
    mujoco_handler = teledex.MujocoHandler(model=model, data=data)
    session.add_handler(mujoco_handler)
    mujoco_handler.link_body(name="eef_target", position_origin=np.array([0.0, 0.0, 0.5]))
    session.start()

    t_end = time.time() + args.seconds if args.seconds > 0 else float("inf")
    headless = args.headless or not os.environ.get("DISPLAY")
    try:
        if headless:
            while time.time() < t_end:
                mujoco.mj_step(model, data)
                time.sleep(model.opt.timestep)
        else:
            import mujoco.viewer

            with mujoco.viewer.launch_passive(model, data) as viewer:
                while viewer.is_running() and time.time() < t_end:
                    mujoco.mj_step(model, data)
                    viewer.sync()
                    time.sleep(model.opt.timestep)
    finally:
        session.stop()
    print("final eef_target position:", " ".join(f"{v:.6f}" for v in data.mocap_pos[0]))


if __name__ == "__main__":
    main()
