"""An emulated Feetech bus of STS3215 servos on a pseudo-terminal, for tests and trying the SO-101
driver without an arm.

:class:`EmulatedBus` opens a pty; the driver opens its other end (``bus.port``) with the real SDK and
pyserial, exactly as a USB adapter. It speaks the part of the Feetech protocol the driver uses: ping,
read, write, sync read, sync write, checksums, status packets with the error byte, and the control
table entries involved (model number, position limits, homing offset, torque enable, goal position,
present position/speed/load/voltage/temperature/status). Each servo is a position servo with a speed
limit (present moves toward the goal at ``speed`` ticks/s while torque is on; a limp servo stays
where it is, or where :meth:`EmulatedBus.move` puts it). Faults on request: a servo that stops
answering (:meth:`silence`), corrupted status packets (:meth:`corrupt`), status bits such as overload
(:meth:`set_status`); :meth:`close` is the adapter unplugged.

    python -m teledex_rt.robot.feetech_sim     # prints the pty path, serves until Ctrl-C
"""

from __future__ import annotations

import os
import select
import sys
import threading
import time
from dataclasses import dataclass, field

from .feetech import (GOAL_POSITION, HOMING_OFFSET, MAX_POSITION_LIMIT, MIN_POSITION_LIMIT, MODEL_NUMBER,
                      MODEL_STS3215, PRESENT_POSITION, STATUS, TICKS_PER_TURN, TORQUE_ENABLE,
                      decode_sign_magnitude)

INST_PING, INST_READ, INST_WRITE, INST_SYNC_READ, INST_SYNC_WRITE = 1, 2, 3, 0x82, 0x83
BROADCAST = 0xFE


@dataclass
class Servo:
    """One emulated STS3215: its control table and its shaft angle (raw encoder ticks)."""

    id: int
    raw: float = 2048.0  #: shaft angle [ticks], before the homing offset
    speed: float = 2400.0  #: speed limit [ticks/s] (~3.7 rad/s, an STS3215 at 7.4 V)
    table: bytearray = field(default_factory=lambda: bytearray(256))
    status: int = 0
    silent: bool = False
    last: float = field(default_factory=time.monotonic)
    velocity: float = 0.0

    def __post_init__(self) -> None:
        self.table[5] = self.id
        self._put(MODEL_NUMBER[0], MODEL_STS3215)
        self._put(MIN_POSITION_LIMIT[0], 0)
        self._put(MAX_POSITION_LIMIT[0], TICKS_PER_TURN - 1)
        self.table[62] = 74  # 7.4 V
        self.table[63] = 30  # 30 C
        self._put(GOAL_POSITION[0], int(self.present()))

    def _put(self, addr: int, value: int) -> None:
        self.table[addr] = value & 0xFF
        self.table[addr + 1] = (value >> 8) & 0xFF

    def _get(self, addr: int) -> int:
        return self.table[addr] | (self.table[addr + 1] << 8)

    def offset(self) -> int:
        return decode_sign_magnitude(self._get(HOMING_OFFSET[0]), 11)

    def present(self) -> float:
        return (self.raw - self.offset()) % TICKS_PER_TURN

    def step(self, now: float) -> None:
        dt, self.last = now - self.last, now
        self.velocity = 0.0
        if self.table[TORQUE_ENABLE[0]] and dt > 0:
            err = self._get(GOAL_POSITION[0]) - self.present()
            move = max(-self.speed * dt, min(self.speed * dt, err))
            self.raw += move
            self.velocity = move / dt
        self._put(PRESENT_POSITION, int(round(self.present())) % TICKS_PER_TURN)
        v = int(round(self.velocity))
        self._put(58, (-v | (1 << 15)) if v < 0 else v)
        self.table[STATUS] = self.status
        self.table[66] = 1 if abs(self.velocity) > 1 else 0


def _packet(sid: int, error: int, params: bytes = b"") -> bytearray:
    body = bytearray([sid, len(params) + 2, error]) + bytearray(params)
    return bytearray([0xFF, 0xFF]) + body + bytearray([(~sum(body)) & 0xFF])


class EmulatedBus:
    """STS3215 servos ``ids`` on a pseudo-terminal; the driver opens :attr:`port`.

    Args:
        ids: Servo ids on the bus.
        positions: Initial present positions [ticks] per id (default 2048, the middle of a turn).
    """

    def __init__(self, ids=(1, 2, 3, 4, 5, 6), positions: dict | None = None):
        import tty

        self._master, slave = os.openpty()
        tty.setraw(slave)
        self.port = os.ttyname(slave)
        self._slave = slave  # kept open so the pty lives until close()
        self.servos = {i: Servo(i, raw=float((positions or {}).get(i, 2048))) for i in ids}
        self._corrupt = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.packets = 0  #: instruction packets handled
        self._thread = threading.Thread(target=self._serve, name="feetech-bus", daemon=True)
        self._thread.start()

    # ---- faults and scripting ----------------------------------------------------------------

    def silence(self, sid: int, silent: bool = True) -> None:
        """The servo stops answering (a loose cable), or answers again."""
        with self._lock:
            self.servos[sid].silent = silent

    def corrupt(self, n: int = 1) -> None:
        """The next ``n`` status packets get a wrong checksum."""
        with self._lock:
            self._corrupt += n

    def set_status(self, sid: int, bits: int) -> None:
        """Status bits of a servo (32 overload, 4 overheat, ...), in its status packets and register 65."""
        with self._lock:
            self.servos[sid].status = bits

    def move(self, sid: int, present: float) -> None:
        """Put a servo's shaft where its present position reads ``present`` [ticks] (moved by hand)."""
        with self._lock:
            s = self.servos[sid]
            s.raw = present + s.offset()
            s.step(time.monotonic())

    def present(self, sid: int) -> int:
        with self._lock:
            s = self.servos[sid]
            s.step(time.monotonic())
            return int(round(s.present())) % TICKS_PER_TURN

    def torque(self, sid: int) -> bool:
        with self._lock:
            return bool(self.servos[sid].table[TORQUE_ENABLE[0]])

    def close(self) -> None:
        """The adapter unplugged: the driver's next read or write fails."""
        self._stop.set()
        self._thread.join(1.0)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> "EmulatedBus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- the protocol ------------------------------------------------------------------------

    def _send(self, pkt: bytearray) -> None:
        if self._corrupt:
            self._corrupt -= 1
            pkt[-1] ^= 0x5A
        os.write(self._master, bytes(pkt))

    def _serve(self) -> None:
        buf = bytearray()
        while not self._stop.is_set():
            r, _, _ = select.select([self._master], [], [], 0.05)
            if not r:
                continue
            try:
                buf += os.read(self._master, 1024)
            except OSError:
                return
            while True:
                i = buf.find(b"\xff\xff")
                if i < 0:
                    buf.clear()
                    break
                del buf[:i]
                if len(buf) < 4 or len(buf) < buf[3] + 4:
                    break
                n = buf[3] + 4
                pkt, buf = bytes(buf[:n]), buf[n:]
                if (~sum(pkt[2:-1])) & 0xFF != pkt[-1]:
                    continue  # a servo ignores a packet with a bad checksum
                with self._lock:
                    self.packets += 1
                    self._handle(pkt[2], pkt[4], pkt[5:-1])

    def _reply(self, s: Servo, params: bytes = b"") -> None:
        if not s.silent:
            self._send(_packet(s.id, s.status, params))

    def _handle(self, sid: int, inst: int, p: bytes) -> None:
        now = time.monotonic()
        for s in self.servos.values():
            s.step(now)
        if inst == INST_SYNC_WRITE and sid == BROADCAST:
            addr, ln = p[0], p[1]
            for k in range(2, len(p), ln + 1):
                s = self.servos.get(p[k])
                if s is not None:
                    s.table[addr:addr + ln] = p[k + 1:k + 1 + ln]
            return
        if inst == INST_SYNC_READ and sid == BROADCAST:
            addr, ln = p[0], p[1]
            for target in p[2:]:
                s = self.servos.get(target)
                if s is not None:
                    self._reply(s, bytes(s.table[addr:addr + ln]))
            return
        s = self.servos.get(sid)
        if s is None:
            return
        if inst == INST_PING:
            self._reply(s)
        elif inst == INST_READ:
            self._reply(s, bytes(s.table[p[0]:p[0] + p[1]]))
        elif inst == INST_WRITE:
            s.table[p[0]:p[0] + len(p) - 1] = p[1:]
            if p[0] <= TORQUE_ENABLE[0] < p[0] + len(p) - 1:
                s.last = now
            self._reply(s)


def main() -> int:
    bus = EmulatedBus()
    print(f"an emulated SO-101 bus (servos 1-6) at {bus.port}; Ctrl-C ends", flush=True)
    try:
        while True:
            time.sleep(1)
    except KeyboardInterrupt:
        bus.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
