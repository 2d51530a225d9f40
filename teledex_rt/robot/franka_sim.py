"""franky-sim, a libfranka-protocol server with MuJoCo behind it, started for `run --driver franka`
without a robot (tests, the benchmark, trying it out):

    python -m teledex_rt.robot.franka_sim --host 127.0.0.2 [--q Q1,...,Q7]

then ``teledex-rt run --robot fr3 --driver franka --host 127.0.0.2 --realtime ignore``. franky-sim
(PyPI, Apache-2.0) is the test extra's; it runs the FR3 at 1 kHz on this machine's clock, without
the real robot's reflexes.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

#: The FR3's "ready" pose [rad] (inside fr3.toml's limits and workspace).
READY = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)
_READY_LINE = "serving"


def start(host: str, q: tuple = READY, timeout: float = 60.0, reflex_file: str = "") -> subprocess.Popen:
    """Start the simulator on ``host`` (a loopback address: 127.x.y.z) at joints ``q`` [rad] and wait
    until it accepts connections.

    Raises:
        RuntimeError: it did not come up within ``timeout`` [s] (its output is in the message).
    """
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    cmd = [sys.executable, "-m", "teledex_rt.robot.franka_sim", "--host", host, "--q", ",".join(map(str, q))]
    if reflex_file:
        cmd += ["--reflex-file", reflex_file]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    t_end = time.monotonic() + timeout
    seen = []
    while time.monotonic() < t_end:
        line = proc.stdout.readline()
        if not line:
            break
        seen.append(line)
        if line.startswith(_READY_LINE):
            return proc
    proc.kill()
    proc.wait()
    raise RuntimeError(f"franky-sim on {host} did not start: {''.join(seen)[-2000:]}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m teledex_rt.robot.franka_sim", description=__doc__.split("\n")[0])
    p.add_argument("--host", default="127.0.0.2", help="loopback address to serve on (127.x.y.z)")
    p.add_argument("--q", default=",".join(map(str, READY)), help="initial joints, 7 numbers [rad]")
    p.add_argument("--reflex-file", default="", metavar="PATH",
                   help="tests: when this file appears, abort the running motion as a joint reflex would (once)")
    args = p.parse_args(argv)
    q = tuple(float(x) for x in args.q.split(","))
    if len(q) != 7:
        p.error(f"--q: 7 numbers [rad], got {len(q)}")
    import franky_sim
    from franky_sim.mujoco_simulator import MujocoSimulator

    with MujocoSimulator(enable_visualization=False) as sim:
        sim.add_robot(initial_q=q)
        with franky_sim.SimulationServer(sim, hostname_candidates=[args.host]) as server:
            print(f"{_READY_LINE} an FR3 on {args.host}", flush=True)
            try:
                if not args.reflex_file:
                    server.run_forever()
                fired, k = False, 0
                while True:  # franky-sim has no reflexes: the protocol's abort, injected on request
                    server.run_once()
                    k += 1
                    if not fired and k % 50 == 0 and os.path.exists(args.reflex_file):
                        fired = _reflex(server.robot_servers[0])
            except KeyboardInterrupt:
                pass
    return 0


def _reflex(rs) -> bool:
    """End the running motion with libfranka's "aborted by reflex" reply (what a collision does)."""
    from franky_sim.franka_robot_protocol import BaseCommand, MoveStatus, RobotCommand

    motion = getattr(rs, "_FrankaRobotServer__current_motion_id", 0)
    if not motion:
        return False
    rs.stop_motion(send_preemption_signal=False)
    BaseCommand.send_response(rs._tcp_socket, RobotCommand.kMove, motion, MoveStatus.kReflexAborted)
    print("reflex injected", flush=True)
    return True


if __name__ == "__main__":
    sys.exit(main())
