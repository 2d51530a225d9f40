"""ROS 2 over Zenoh: the controller's commands as ROS 2 messages, so a ROS 2 arm driver can follow them
(pip extra ``ros2``: eclipse-zenoh and rosbags).

Topics, under a namespace ``NS`` (``run --ros2-namespace``; default the Zenoh prefix of ``--source
zenoh:PREFIX``, else ``teledex/<controller>``):

- ``/NS/joint_command``: ``sensor_msgs/msg/JointState``: the commanded joints (``name``: the controller's
  joints, ``position`` [rad], ``velocity`` [rad/s]; ``effort`` empty), at most ``rate`` per second, the
  latest tick each time (the command is jerk-limited, so a driver may interpolate between them).
- ``/NS/joint_states``: ``sensor_msgs/msg/JointState``: the robot's measured joints, where the driver
  measures them (``run --driver franka|so101``).
- ``/NS/ee_target``: ``geometry_msgs/msg/PoseStamped``: the EE pose of the command (base frame, the
  controller's ``base_frame``; [m], unit quaternion), while tracking only.
- ``/NS/status``: ``std_msgs/msg/String``: ``tracking``, ``idle: ...``, ``hold: <reason>``, when it changes
  (and once a second).

Every header stamp is the system clock (ROS time) when the tick was handed over [ns since the UNIX
epoch]. Payloads are CDR, little-endian, with the 4-byte encapsulation header (``00 01 00 00``), encoded by
``rosbags``'s ROS 2 Jazzy type store (Apache-2.0; the message definitions are ROS 2's own).

Two ways onto a ROS 2 system (``run --ros2 bridge|rmw``):

- ``bridge``: for ``zenoh-bridge-ros2dds`` (ROS 2 over DDS). The Zenoh key is the topic without its leading
  ``/`` (``teledex/arm1/joint_command``), the payload the CDR bytes of the DDS sample; the bridge routes
  the key to DDS when a ROS 2 node subscribes to the topic (the type comes from that subscriber).
- ``rmw``: for ``rmw_zenoh`` (ROS 2 Jazzy >= 0.2.4, Kilted, Rolling; its router ``rmw_zenohd``). The key is
  rmw_zenoh's ``<domain>/<topic>/<pkg>::msg::dds_::<Name>_/<RIHS01 type hash>``, e.g.
  ``0/teledex/arm1/joint_command/sensor_msgs::msg::dds_::JointState_/RIHS01_a13ee3a3...``; each sample
  carries rmw_zenoh's 33-byte attachment (int64 sequence number from 1, int64 source timestamp [ns], the
  length 16 as one byte, a 16-byte publisher id: little-endian, zenoh-ext serialisation), without which
  an rmw_zenoh subscriber drops the message. No liveliness tokens are declared: the topics reach
  subscribers but ``ros2 topic list`` does not show them.

Nothing here was run against a ROS 2 system (none is installable on this project's machines): the key
expressions, type hashes and attachment follow rmw_zenoh's design document and sources, and the tests
check them as a ROS 2 subscriber would read them on a real Zenoh session, the CDR decoded by hand.
"""

from __future__ import annotations

import functools
import logging
import re
import secrets
import struct
import threading
import time

import numpy as np

from ..errors import ConfigError

log = logging.getLogger(__name__)

MODES = ("bridge", "rmw")
TOPICS = {  # topic (under NS) -> its ROS 2 type
    "joint_command": "sensor_msgs/msg/JointState",
    "joint_states": "sensor_msgs/msg/JointState",
    "ee_target": "geometry_msgs/msg/PoseStamped",
    "status": "std_msgs/msg/String",
}
_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*$")


def check_namespace(ns: str) -> str:
    """A ROS 2 namespace (``teledex/arm1``; a leading ``/`` is dropped), checked against ROS 2's name rules."""
    s = ns.strip("/")
    if not _NAME_RE.match(s) or "__" in s:
        raise ConfigError("--ros2-namespace", ns, "ROS 2 name tokens separated by '/': each a letter, then letters, "
                          "digits or '_' (no '-', no '__'), e.g. teledex/arm1")
    return s


@functools.lru_cache(maxsize=1)
def type_store():
    """rosbags' ROS 2 Jazzy type store (built once, at the first call)."""
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:
        raise ConfigError("--ros2", str(exc), "the ros2 extra installed: pip install 'teledex-rt[ros2]'") from None
    return get_typestore(Stores.ROS2_JAZZY)


def rmw_key(domain: int, topic: str, msgtype: str, type_hash: str) -> str:
    """rmw_zenoh's key expression of a topic: ``<domain>/<topic>/<pkg>::msg::dds_::<Name>_/<hash>``."""
    pkg, kind, name = msgtype.split("/")
    return f"{domain}/{topic.strip('/')}/{pkg}::{kind}::dds_::{name}_/{type_hash}"


def attachment(seq: int, stamp_ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's attachment: int64 sequence number, int64 source timestamp [ns], 16 (one byte), gid."""
    return struct.pack("<qqB", seq, stamp_ns, 16) + gid


class Ros2Publisher:
    """Publishes a controller's ticks as ROS 2 messages over a Zenoh session (see the module docstring).

    :meth:`tick` (the control thread: stores the tick, nothing else) hands over; a thread of its own
    encodes and publishes the latest one at most ``rate`` times per second, so the control loop never
    waits on the encoding or the network.

    Args:
        session: An open Zenoh session. namespace: The topics' namespace (checked).
        joints: The arm's joint names (the order of ``q``). base_frame: ``frame_id`` of the EE pose.
        mode: ``bridge`` or ``rmw``. domain: ROS 2 domain id (``rmw``), 0..232. rate: [Hz], > 0.
    """

    def __init__(self, session, namespace: str, joints, base_frame: str, mode: str = "bridge", domain: int = 0,
                 rate: float = 100.0):
        if mode not in MODES:
            raise ConfigError("--ros2", mode, " or ".join(MODES))
        if not (isinstance(domain, int) and 0 <= domain <= 232):
            raise ConfigError("--ros2-domain", domain, "a ROS 2 domain id, an integer in [0, 232]")
        if not (np.isfinite(rate) and 0 < rate <= 1000):
            raise ConfigError("--ros2-rate", rate, "a publishing rate in (0, 1000] Hz")
        self.ns, self.mode, self.domain, self.rate = check_namespace(namespace), mode, domain, float(rate)
        self.joints, self.base_frame = [str(j) for j in joints], base_frame
        ts = self.ts = type_store()
        T = ts.types
        self._JS, self._PS, self._S = T["sensor_msgs/msg/JointState"], T["geometry_msgs/msg/PoseStamped"], \
            T["std_msgs/msg/String"]
        self._H, self._Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
        self._Pose, self._P, self._Q = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/Point"], \
            T["geometry_msgs/msg/Quaternion"]
        self.keys: dict[str, str] = {}
        self._pubs = {}
        self._seq = {}
        self._gid = {}
        for topic, msgtype in TOPICS.items():
            full = f"{self.ns}/{topic}"
            key = full if mode == "bridge" else rmw_key(domain, full, msgtype, ts.hash_rihs01(msgtype))
            self.keys[topic] = key
            self._pubs[topic] = session.declare_publisher(key)
            self._seq[topic] = 0
            self._gid[topic] = secrets.token_bytes(16)
        self.published = dict.fromkeys(TOPICS, 0)  #: messages put, per topic
        self._slot = None
        self._cv = threading.Condition()
        self._stop = False
        self._status = ("", -1e18)
        self._thread = threading.Thread(target=self._run, name="ros2-publisher", daemon=True)
        self._thread.start()

    # ---- the control thread ------------------------------------------------------------------------
    def tick(self, tick, q_measured=None, dq_measured=None) -> None:
        """Hand over one tick (and the robot's measured joints [rad], [rad/s], if any). Cheap: the latest
        tick replaces one not yet published."""
        # copies: a driver may reuse its state arrays for the next cycle while this thread encodes them
        qm = None if q_measured is None else np.array(q_measured, dtype=float)
        dqm = None if dq_measured is None else np.array(dq_measured, dtype=float)
        with self._cv:
            self._slot = (time.time_ns(), tick, qm, dqm)
            self._cv.notify()

    # ---- the publishing thread ---------------------------------------------------------------------
    def _run(self) -> None:
        period = 1.0 / self.rate
        next_t = time.monotonic()
        while True:
            with self._cv:
                while self._slot is None and not self._stop:
                    self._cv.wait(0.5)
                if self._slot is None:
                    return
                item, self._slot = self._slot, None
            try:
                self._publish(*item)
            except Exception as exc:  # noqa: BLE001 - the network never takes the control loop down
                log.warning("ROS 2 publish failed: %s", exc)
            next_t = max(next_t + period, time.monotonic())
            time.sleep(max(0.0, next_t - time.monotonic()))

    def _put(self, topic: str, msg, stamp_ns: int) -> None:
        data = bytes(self.ts.serialize_cdr(msg, TOPICS[topic]))
        self._seq[topic] += 1
        if self.mode == "rmw":
            self._pubs[topic].put(data, attachment=attachment(self._seq[topic], stamp_ns, self._gid[topic]))
        else:
            self._pubs[topic].put(data)
        self.published[topic] += 1

    def _header(self, stamp_ns: int, frame: str = ""):
        return self._H(stamp=self._Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000),
                       frame_id=frame)

    def _joints(self, stamp_ns: int, q, dq):
        n = len(self.joints)
        return self._JS(header=self._header(stamp_ns), name=self.joints,
                        position=np.asarray(q[:n], dtype=np.float64), velocity=np.asarray(dq[:n], dtype=np.float64),
                        effort=np.zeros(0))

    def _publish(self, stamp_ns: int, tick, q_measured, dq_measured) -> None:
        if not (np.all(np.isfinite(tick.q)) and np.all(np.isfinite(tick.dq))):
            return  # never a NaN command, on any transport
        self._put("joint_command", self._joints(stamp_ns, tick.q, tick.dq), stamp_ns)
        if q_measured is not None:
            dq = dq_measured if dq_measured is not None else np.zeros(len(q_measured))
            self._put("joint_states", self._joints(stamp_ns, q_measured, dq), stamp_ns)
        if tick.status.value == "tracking":
            p, w = tick.ee_pos, tick.ee_quat  # (w, x, y, z)
            pose = self._Pose(position=self._P(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                              orientation=self._Q(x=float(w[1]), y=float(w[2]), z=float(w[3]), w=float(w[0])))
            self._put("ee_target", self._PS(header=self._header(stamp_ns, self.base_frame), pose=pose), stamp_ns)
        text = tick.status.value if tick.status.value == "tracking" else f"{tick.status.value}: {tick.reason}"
        last, at = self._status
        if text != last or stamp_ns - at >= 1_000_000_000:
            self._status = (text, stamp_ns)
            self._put("status", self._S(data=text), stamp_ns)

    def close(self) -> None:
        """Publish what is handed over, then stop."""
        with self._cv:
            self._stop = True
            self._cv.notify()
        self._thread.join(2.0)
        for p in self._pubs.values():
            try:
                p.undeclare()
            except Exception:  # noqa: BLE001
                pass
