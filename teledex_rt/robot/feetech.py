"""SO-100 / SO-101 arms: STS3215 servos on a Feetech serial bus, as a :class:`~teledex_rt.robot.base.Robot`.

Through the vendor's SDK (``feetech-servo-sdk``, module ``scservo_sdk``; pip extra ``so101``) and
pyserial. Each command is one sync write of the goal positions; each reading one sync read of the
present block (position, speed, load, voltage, temperature, status: 11 bytes from address 56) of every
servo. For six servos that exchange is 142 bytes (sync write 26, sync read request 14, six status
packets of 17), 1.42 ms on the wire at 1 Mbit/s (10 bits a byte), plus each servo's return delay
(LeRobot sets it to 0) and the USB adapter's turnaround (not measured here: no real adapter on the
test machines), which set the practical rate; ``controllers/so101.toml`` runs the pipeline at 100 Hz. The driver's own cost per exchange is measured by ``benchmarks/bench_so101.py``
(over the emulated bus, which has no wire time).

Calibration is LeRobot's (``Calibration``): per motor its id, drive mode, homing offset (written to
the servo, so its present position is already offset) and range min/max [ticks]. A LeRobot user's
``~/.cache/huggingface/lerobot/calibration/robots/so101_follower/<id>.json`` works as it is;
``teledex-rt calibrate --driver so101`` writes the same format. Joint angle [rad] =
sign * (ticks - (range_min + range_max) / 2) * 2 pi / 4096 (+ the controller's ``zero_offset``): the
URDF's zero at the middle of the calibrated range, as LeRobot's degree mode; drive_mode 1 flips the sign.

Safety: at connect every servo must answer, and every joint's controller limits must lie inside its
calibrated range (else refused, naming the joint); the goal is set to the present position before
torque is enabled, so nothing jumps. A servo that stops answering, a corrupted status packet or a
status bit (overload, overheat, voltage, sensor, current, angle) is a fault: nothing more is written,
the servos hold their last goal themselves, and :meth:`~SO101Robot.recover` clears it once every servo
answers with a clean status. A lost port (the adapter unplugged) ends the run. Torque stays on at
disconnect (the arm holds its pose; an SO-101 with torque off falls): ``torque(False)`` releases it.

Units: [rad], [rad/s], servo positions in ticks (4096 per turn).
"""

from __future__ import annotations

import json
import logging
import math
import os
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..errors import ConfigError
from .base import Command, Health, Robot, RobotError, RobotState

log = logging.getLogger(__name__)

TICKS_PER_TURN = 4096
RAD_PER_TICK = 2.0 * math.pi / TICKS_PER_TURN
MODEL_STS3215 = 777

# STS3215 control table (the entries the driver uses): address, bytes
MODEL_NUMBER = (3, 2)
MIN_POSITION_LIMIT = (9, 2)
MAX_POSITION_LIMIT = (11, 2)
HOMING_OFFSET = (31, 2)  # sign-magnitude, sign in bit 11
TORQUE_ENABLE = (40, 1)
GOAL_POSITION = (42, 2)
LOCK = (55, 1)
PRESENT = (56, 11)  # present position (2), speed (2), load (2), voltage (1), temperature (1), -, status (1), moving (1)
PRESENT_POSITION = 56
STATUS = 65
#: Status bits (the status packets' error byte and register 65)
STATUS_BITS = {1: "input voltage", 2: "angle sensor", 4: "overheat", 8: "overcurrent", 32: "overload"}

_FIELDS = ("id", "drive_mode", "homing_offset", "range_min", "range_max")


def _library():
    try:
        import scservo_sdk
    except ImportError as exc:
        raise RobotError(f"the SO-101 driver needs feetech-servo-sdk ({exc}); install it with: "
                         "pip install 'teledex-rt[so101]'") from None
    return scservo_sdk


def status_text(bits: int) -> str:
    """The names of the status bits set in ``bits`` ("" when none)."""
    return ", ".join(name for b, name in STATUS_BITS.items() if bits & b)


def encode_sign_magnitude(value: int, sign_bit: int = 11) -> int:
    return (-value | (1 << sign_bit)) if value < 0 else value


def decode_sign_magnitude(raw: int, sign_bit: int = 11) -> int:
    return -(raw & ~(1 << sign_bit)) if raw & (1 << sign_bit) else raw


@dataclass(frozen=True)
class MotorCalibration:
    """One motor of a LeRobot calibration file (ticks)."""

    id: int
    drive_mode: int
    homing_offset: int
    range_min: int
    range_max: int

    @property
    def mid(self) -> float:
        return 0.5 * (self.range_min + self.range_max)

    @property
    def sign(self) -> float:
        return -1.0 if self.drive_mode else 1.0


class Calibration:
    """A LeRobot SO-100/SO-101 calibration: motor name -> :class:`MotorCalibration`.

    Raises:
        ConfigError: a missing or non-integer field, an id outside [0, 252] or repeated, a drive mode
            other than 0/1, a homing offset outside [-2047, 2047], a range outside [0, 4095] or empty.
    """

    def __init__(self, motors: dict, source: str = "calibration"):
        self.source = source
        if not isinstance(motors, dict) or not motors:
            raise ConfigError(source, type(motors).__name__, "a JSON object: motor name -> {id, drive_mode, "
                                                            "homing_offset, range_min, range_max}")
        out = {}
        for name, m in motors.items():
            where = f"{source}: {name}"
            if not isinstance(m, dict):
                raise ConfigError(where, m, "an object with " + ", ".join(_FIELDS))
            missing = [f for f in _FIELDS if f not in m]
            if missing:
                raise ConfigError(f"{where}.{missing[0]}", None, "an integer (LeRobot's calibration fields: "
                                                                 + ", ".join(_FIELDS) + ")")
            vals = {}
            for f in _FIELDS:
                v = m[f]
                if isinstance(v, bool) or not isinstance(v, int):
                    raise ConfigError(f"{where}.{f}", v, "an integer")
                vals[f] = v
            for f, lo, hi in (("id", 0, 252), ("drive_mode", 0, 1), ("homing_offset", -2047, 2047),
                              ("range_min", 0, 4095), ("range_max", 0, 4095)):
                if not lo <= vals[f] <= hi:
                    raise ConfigError(f"{where}.{f}", vals[f], f"an integer in [{lo}, {hi}]")
            if vals["range_min"] >= vals["range_max"]:
                raise ConfigError(f"{where}.range_max", vals["range_max"],
                                  f"greater than range_min = {vals['range_min']}")
            out[name] = MotorCalibration(**vals)
        ids = [m.id for m in out.values()]
        if len(set(ids)) != len(ids):
            raise ConfigError(f"{source}: id", ids, "a different id for every motor")
        self.motors: dict[str, MotorCalibration] = out

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Calibration":
        """Read a LeRobot calibration JSON file.

        Raises:
            ConfigError: unreadable, not JSON, or a bad field (named).
        """
        path = os.fspath(path)
        try:
            with open(path, encoding="utf-8") as f:
                data = json.load(f)
        except OSError as exc:
            raise ConfigError("--calibration", path, f"a readable LeRobot calibration file ({exc.strerror})") from None
        except json.JSONDecodeError as exc:
            raise ConfigError("--calibration", path, f"JSON (line {exc.lineno}: {exc.msg})") from None
        return cls(data, source=path)

    def to_json(self) -> str:
        """The file's text exactly as LeRobot writes it (``json.dump(..., indent=4)``)."""
        return json.dumps({n: {f: getattr(m, f) for f in _FIELDS} for n, m in self.motors.items()}, indent=4)

    def save(self, path: str | os.PathLike) -> None:
        """Write a new file; an existing one is never replaced (someone's calibration).

        Raises:
            ConfigError: the file exists or cannot be created.
        """
        path = os.fspath(path)
        try:
            with open(path, "x", encoding="utf-8") as f:
                f.write(self.to_json())
        except FileExistsError:
            raise ConfigError("--out", path, "a file that does not exist yet (a calibration is never "
                                            "overwritten: move the old one away first)") from None
        except OSError as exc:
            raise ConfigError("--out", path, f"a file that can be created ({exc.strerror})") from None

    def to_rad(self, name: str, ticks: float) -> float:
        m = self.motors[name]
        return m.sign * (ticks - m.mid) * RAD_PER_TICK

    def to_ticks(self, name: str, rad: float) -> int:
        m = self.motors[name]
        return int(round(m.mid + m.sign * rad / RAD_PER_TICK))

    def range_rad(self, name: str) -> tuple[float, float]:
        """The calibrated range of a motor as joint angles [rad] (low, high)."""
        m = self.motors[name]
        a, b = self.to_rad(name, m.range_min), self.to_rad(name, m.range_max)
        return (min(a, b), max(a, b))


class SO101Robot(Robot):
    """An SO-100/SO-101 arm on a Feetech bus at ``port``.

    Args:
        port: The serial device (``/dev/ttyACM0``; a pseudo-terminal for the emulated bus).
        calibration: The arm's :class:`Calibration` (every joint, and the gripper if it has one).
        joint_names: The commanded arm joints (the controller's), each a motor of the calibration.
        lower, upper: The controller's position limits [rad]; they must lie inside the calibrated ranges.
        zero_offset: Per joint [rad], added to the calibrated angle (URDF zero vs. the range's middle).
        gripper: The gripper's motor name (held where it is at connect; :meth:`set_gripper` moves it), or "".
        baudrate: The bus rate [bit/s] (the STS3215's default 1 000 000).
        dry_run: Connect and read, never enable torque or write a goal.

    Raises:
        ConfigError: a joint without a motor in the calibration, or limits outside the calibrated range.
    """

    real = True

    def __init__(self, port: str, calibration: Calibration, joint_names: Sequence[str], lower: Sequence[float],
                 upper: Sequence[float], zero_offset: Sequence[float] | None = None, gripper: str = "gripper",
                 baudrate: int = 1_000_000, dry_run: bool = False):
        super().__init__(joint_names, lower, upper)
        if not isinstance(port, str) or not port:
            raise ConfigError("--port", port, "the serial device of the servo bus, e.g. /dev/ttyACM0")
        cal = calibration
        missing = [j for j in self.joint_names if j not in cal.motors]
        if missing:
            raise ConfigError(f"{cal.source}", ", ".join(missing),
                              f"a calibration with every joint of the controller ({', '.join(self.joint_names)})")
        self.zero = np.zeros(self.n) if zero_offset is None else np.asarray(zero_offset, float)
        if self.zero.shape != (self.n,):
            raise ConfigError("so101.zero_offset", list(self.zero), f"{self.n} numbers [rad]")
        for i, j in enumerate(self.joint_names):  # the controller's limits inside the calibrated range
            lo, hi = cal.range_rad(j)
            lo, hi = lo + self.zero[i], hi + self.zero[i]
            if self.lower[i] < lo - 1e-9 or self.upper[i] > hi + 1e-9:
                raise ConfigError(f"limits of {j}", f"[{self.lower[i]:.4f}, {self.upper[i]:.4f}] rad",
                                  f"inside {j}'s calibrated range [{lo:.4f}, {hi:.4f}] rad ({cal.source}): "
                                  "narrow [limits] or recalibrate")
        self.gripper = gripper if gripper and gripper in cal.motors else ""
        self.port, self.calibration, self.baudrate, self.dry_run = port, cal, int(baudrate), bool(dry_run)
        self._ids = [cal.motors[j].id for j in self.joint_names] + ([cal.motors[self.gripper].id] if self.gripper else [])
        self._motor_names = list(self.joint_names) + ([self.gripper] if self.gripper else [])
        self._sdk = self._port = self._ph = None
        self._ticks = np.zeros(len(self._ids))
        self._speed = np.zeros(len(self._ids))
        self._gripper_goal: int | None = None
        self._fault = ""
        self._recoverable = False
        self._torque = False

    # ---- the bus -------------------------------------------------------------------------------

    def _motor(self, i: int) -> str:
        return f"servo {self._ids[i]} ({self._motor_names[i]})"

    def _lost(self, exc: BaseException) -> RobotError:
        self._fault, self._recoverable = f"the servo bus at {self.port} is gone: {exc}", False
        return RobotError(self._fault)

    def _check(self, what: str, result: int, error: int = 0) -> str:
        """'' when the exchange succeeded, else why (the SDK's result code and status bits named)."""
        sdk = self._sdk
        if result == sdk.COMM_RX_TIMEOUT:
            return f"{what} did not answer"
        if result == sdk.COMM_RX_CORRUPT:
            return f"{what}: corrupted status packet"
        if result != sdk.COMM_SUCCESS:
            return f"{what}: {self._ph.getTxRxResult(result).split('] ')[-1]}"
        if error:
            return f"{what}: {status_text(error) or f'error bits {error}'}"
        return ""

    def _write1(self, i: int, item: tuple, value: int) -> None:
        try:
            res, err = self._ph.write1ByteTxRx(self._port, self._ids[i], item[0], value)
        except (OSError, Exception) as exc:  # pyserial's SerialException, an OSError on a closed pty
            raise self._lost(exc) from None
        why = self._check(self._motor(i), res, err)
        if why:
            raise RobotError(why)

    def _write2(self, i: int, item: tuple, value: int) -> None:
        try:
            res, err = self._ph.write2ByteTxRx(self._port, self._ids[i], item[0], value)
        except Exception as exc:
            raise self._lost(exc) from None
        why = self._check(self._motor(i), res, err)
        if why:
            raise RobotError(why)

    def _sync_read(self) -> str:
        """Read every servo's present block; '' or the first problem (the readings keep their last values)."""
        sdk = self._sdk
        g = sdk.GroupSyncRead(self._port, self._ph, PRESENT[0], PRESENT[1])
        for sid in self._ids:
            g.addParam(sid)
        try:
            if g.txPacket() != sdk.COMM_SUCCESS:
                return "the servo bus did not take the read request"
            for i, sid in enumerate(self._ids):
                data, res, err = self._ph.readRx(self._port, sid, PRESENT[1])
                why = self._check(self._motor(i), res, err)
                if why:
                    return why
                pos = data[0] | (data[1] << 8)
                spd = decode_sign_magnitude(data[2] | (data[3] << 8), 15)
                status = data[STATUS - PRESENT_POSITION]
                if status:
                    return f"{self._motor(i)}: {status_text(status) or f'status {status}'}"
                self._ticks[i] = pos
                self._speed[i] = spd
        except Exception as exc:
            raise self._lost(exc) from None
        return ""

    def _sync_write(self, ticks: Sequence[int]) -> None:
        sdk = self._sdk
        g = sdk.GroupSyncWrite(self._port, self._ph, GOAL_POSITION[0], GOAL_POSITION[1])
        for sid, t in zip(self._ids, ticks):
            t = int(min(max(t, 0), TICKS_PER_TURN - 1))
            g.addParam(sid, [t & 0xFF, (t >> 8) & 0xFF])
        try:
            res = g.txPacket()
        except Exception as exc:
            raise self._lost(exc) from None
        if res != sdk.COMM_SUCCESS:
            self._set_fault(f"the goal could not be written ({self._ph.getTxRxResult(res)})")

    def _set_fault(self, why: str) -> None:
        if not self._fault:
            self._fault, self._recoverable = why, True
            log.error("SO-101: %s", why)

    # ---- lifecycle ---------------------------------------------------------------------------

    def _connect(self) -> None:
        sdk = _library()
        self._sdk = sdk
        port = sdk.PortHandler(self.port)
        try:
            ok = port.openPort() and port.setBaudRate(self.baudrate)
        except Exception as exc:
            raise RobotError(f"cannot open the servo bus at {self.port}: {exc} (is the arm's adapter plugged in, "
                             "and this user in the dialout group?)") from None
        if not ok:
            raise RobotError(f"cannot open the servo bus at {self.port} at {self.baudrate} bit/s")
        self._port, self._ph = port, sdk.PacketHandler(0)
        try:
            self._check_bus()
            why = self._sync_read()
            if why:
                raise RobotError(f"SO-101 at {self.port}: {why}")
            q = self._q()
            out = [f"{self.joint_names[i]} {q[i]:.4f} not in [{self.lower[i]:.4f}, {self.upper[i]:.4f}]"
                   for i in range(self.n) if not self.lower[i] <= q[i] <= self.upper[i]]
            if out:
                raise RobotError(f"the SO-101 at {self.port} is outside the controller's joint limits: "
                                 f"{'; '.join(out)} rad; move it inside by hand (torque is off) and run again")
            self._fault, self._recoverable = "", False
            if self.gripper:
                self._gripper_goal = int(self._ticks[-1])
            if not self.dry_run:
                self._hold_here_and_enable()
        except BaseException:
            try:
                port.closePort()
            except Exception:
                pass
            self._port = None
            raise

    #: pings per servo at connect before it counts as silent (a lost packet on a busy USB adapter or a
    #: loaded host is not a missing servo; LeRobot retries the same way)
    PING_TRIES = 3

    def _check_bus(self) -> None:
        for i, sid in enumerate(self._ids):
            for _ in range(self.PING_TRIES):
                try:
                    model, res, err = self._ph.ping(self._port, sid)
                except Exception as exc:
                    raise self._lost(exc) from None
                why = self._check(self._motor(i), res, err)
                if not why:
                    break
            if why:
                raise RobotError(f"SO-101 at {self.port}: {why} (wiring, power, or the calibration's ids)")
            if model != MODEL_STS3215:
                raise RobotError(f"SO-101 at {self.port}: {self._motor(i)} is model {model}, not an STS3215 "
                                 f"({MODEL_STS3215})")

    def _hold_here_and_enable(self) -> None:
        """Goal = present position, then torque on: nothing moves when the servos wake up. If the goal
        could not be written the torque stays off (an old goal in a servo would be a jump)."""
        self._sync_write([int(t) for t in self._ticks])
        if self._fault:  # stays a (recoverable) fault: the next recovery tries again
            raise RobotError(f"SO-101 at {self.port}: {self._fault}: torque left off")
        for i in range(len(self._ids)):
            self._write1(i, TORQUE_ENABLE, 1)
        self._torque = True

    def torque(self, on: bool) -> None:
        """Torque on (holding the present position) or off (the arm goes limp: hold it)."""
        self._require_connected("torque()")
        if on:
            self._hold_here_and_enable()
        else:
            for i in range(len(self._ids)):
                self._write1(i, TORQUE_ENABLE, 0)
            self._torque = False

    def _disconnect(self) -> None:
        try:
            if self._port is not None:
                self._port.closePort()
        except Exception:
            pass
        self._port = None

    # ---- state and command -----------------------------------------------------------------

    def _q(self) -> np.ndarray:
        return np.array([self.calibration.to_rad(j, self._ticks[i]) for i, j in enumerate(self.joint_names)]) + self.zero

    def _read_state(self) -> RobotState:
        if self._port is None:
            raise RobotError(self._fault or f"the servo bus at {self.port} is closed")
        why = self._sync_read()
        if why:
            self._set_fault(why)
        sign = np.array([self.calibration.motors[j].sign for j in self.joint_names])
        dq = sign * self._speed[:self.n] * RAD_PER_TICK
        import time

        return RobotState(t=time.monotonic(), q=self._q(), dq=dq)

    def _write_command(self, q: np.ndarray, dq: np.ndarray) -> Command | None:
        if self._fault or self.dry_run or not self._torque:
            return Command(q=q, dq=dq, clamped=False, sent=False)
        ticks = [self.calibration.to_ticks(j, q[i] - self.zero[i]) for i, j in enumerate(self.joint_names)]
        if self.gripper:
            ticks.append(self._gripper_goal)
        self._sync_write(ticks)
        return None if not self._fault else Command(q=q, dq=dq, clamped=False, sent=False)

    def set_gripper(self, fraction: float) -> None:
        """The gripper's goal: 0 = its calibrated range_min, 1 = range_max (sent with the next command)."""
        if not self.gripper:
            raise RobotError("this SO-101 has no gripper motor in its calibration")
        if not math.isfinite(fraction):
            return
        m = self.calibration.motors[self.gripper]
        f = min(max(float(fraction), 0.0), 1.0)
        self._gripper_goal = int(round(m.range_min + f * (m.range_max - m.range_min)))

    # ---- health ------------------------------------------------------------------------------

    def health(self) -> Health:
        return Health(fault=self._fault, recoverable=self._recoverable)

    def recover(self) -> None:
        """Clear a fault once every servo answers with a clean status; hold where the arm is now.

        Raises:
            RobotError: not recoverable, or a servo still faulty (named).
        """
        self._require_connected("recover()")
        super().recover()
        if not self._fault:
            return
        self._check_bus()
        why = self._sync_read()
        if why:
            raise RobotError(f"SO-101 still faulty: {why}")
        log.info("SO-101: recovered from: %s", self._fault)
        self._fault, self._recoverable = "", False
        q = np.clip(self._q(), self.lower, self.upper)
        self._last = Command(q=q, dq=np.zeros(self.n), clamped=False)
        if not self.dry_run:
            self._hold_here_and_enable()


def so101_robot(pipe, port: str, calibration: str, dry_run: bool = False) -> SO101Robot:
    """The (not connected) SO-101 of a pipeline's controller (its joints and limits)."""
    cfg = pipe.config
    if not calibration:
        raise ConfigError("--calibration", calibration, "the arm's LeRobot calibration file (.json); "
                                                        "`teledex-rt calibrate --driver so101` writes one")
    cal = Calibration.load(calibration)
    return SO101Robot(port, cal, cfg.model.joints, pipe.model.lower, pipe.model.upper, dry_run=dry_run)


#: The SO-100/SO-101 follower's motors, as LeRobot names and numbers them.
SO101_MOTORS = {"shoulder_pan": 1, "shoulder_lift": 2, "elbow_flex": 3, "wrist_flex": 4, "wrist_roll": 5, "gripper": 6}


def calibrate(port: str, ask, poll_until_enter, motors: dict | None = None, baudrate: int = 1_000_000) -> Calibration:
    """LeRobot's procedure on a bus: torque off; the operator puts the arm in the middle of its range
    (the homing offsets make that read 2047 and are written to the servos); then moves every joint
    through its whole range while the positions are read (the range min/max). The servos' own
    position limits are set to the ranges.

    Args:
        port: The serial device. motors: name -> id (default :data:`SO101_MOTORS`).
        ask: ``ask(text)`` shows a step and returns when the operator confirms it (Enter).
        poll_until_enter: ``poll_until_enter(text, read)`` shows a step and calls ``read()`` repeatedly
            until the operator confirms.

    Raises:
        RobotError: the bus cannot be opened, or a servo does not answer (named).
    """
    motors = dict(SO101_MOTORS if motors is None else motors)
    cal0 = Calibration({n: {"id": i, "drive_mode": 0, "homing_offset": 0, "range_min": 0, "range_max": 4095}
                        for n, i in motors.items()}, source="calibration")
    names = list(motors)
    bus = SO101Robot(port, cal0, names, [-3.0] * len(names), [3.0] * len(names), gripper="", dry_run=True)
    sdk = _library()
    bus._sdk = sdk
    p = sdk.PortHandler(port)
    try:
        ok = p.openPort() and p.setBaudRate(baudrate)
    except Exception as exc:
        raise RobotError(f"cannot open the servo bus at {port}: {exc}") from None
    if not ok:
        raise RobotError(f"cannot open the servo bus at {port} at {baudrate} bit/s")
    bus._port, bus._ph = p, sdk.PacketHandler(0)
    try:
        bus._check_bus()
        for i in range(len(names)):
            bus._write1(i, TORQUE_ENABLE, 0)
            bus._write1(i, LOCK, 0)  # EEPROM writable
            bus._write2(i, HOMING_OFFSET, 0)
        ask("Move the arm by hand to the middle of its range (LeRobot's calibration pose), then press Enter.")
        why = bus._sync_read()
        if why:
            raise RobotError(f"calibration: {why}")
        offsets = [int(t) - 2047 for t in bus._ticks]
        for i, off in enumerate(offsets):
            bus._write2(i, HOMING_OFFSET, encode_sign_magnitude(off, 11))
        lo = np.full(len(names), np.inf)
        hi = np.full(len(names), -np.inf)

        def read() -> None:
            w = bus._sync_read()
            if w:
                raise RobotError(f"calibration: {w}")
            np.minimum(lo, bus._ticks, out=lo)
            np.maximum(hi, bus._ticks, out=hi)

        poll_until_enter("Move every joint through its whole range (slowly, to both ends), then press Enter.", read)
        read()
        out = {}
        for i, n in enumerate(names):
            a, b = int(lo[i]), int(hi[i])
            if b <= a:
                raise RobotError(f"calibration: {n} (servo {motors[n]}) did not move ({a} ticks): move it to both "
                                 "ends of its range")
            out[n] = {"id": motors[n], "drive_mode": 0, "homing_offset": offsets[i], "range_min": a, "range_max": b}
            bus._write2(i, MIN_POSITION_LIMIT, a)
            bus._write2(i, MAX_POSITION_LIMIT, b)
            bus._write1(i, LOCK, 1)
        return Calibration(out, source=f"calibration of {port}")
    finally:
        try:
            p.closePort()
        except Exception:
            pass
