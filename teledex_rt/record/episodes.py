"""Crash-safe demonstration storage: HDF5 in robomimic's layout, written with h5py.

The file ``demos.hdf5`` that readers open always has robomimic's layout::

    data                      attrs: total (samples), env_args (JSON: robot, controller file and its sha256,
                              filter preset and its sha256, control rate, teledex-rt version; in a consolidated
                              file the latest episode's), robots (several robots only: JSON name -> env_args)
    data/demo_N               attrs: num_samples, task, model_file, complete (True), robot, session, tick_start,
                              env_args, robot_name (several robots only)
    data/demo_N/obs/t                  (T,)    tick time [s]
    data/demo_N/obs/joint_pos          (T, n)  measured joint positions [rad] (after the tick's command)
    data/demo_N/obs/joint_vel          (T, n)  measured joint velocities [rad/s]
    data/demo_N/obs/ee_pos, ee_quat    (T, 3), (T, 4)  EE pose at the command, base frame [m], (w, x, y, z)
    data/demo_N/obs/target_pos         (T, 3)  reference the IK tracked [m]; NaN when not tracking
    data/demo_N/obs/hand_q             (T, m)  finger command [rad] (dexterous mode only)
    data/demo_N/obs/status             (T,)    int8: 0 idle, 1 tracking, 2 hold (attrs: the mapping)
    data/demo_N/obs/<camera>_image     (K, H, W, 3) uint8, chunked + gzip, at the camera rate
    data/demo_N/obs/<camera>_t         (K,)    its times [s]
    data/demo_N/actions                (T, n [+ m])  commanded joints [rad] (arm, then hand)
    data/demo_N/states                 (T, nq + nv)  MuJoCo qpos | qvel
    data/demo_N/rewards, dones         (T,)    robomimic's default keys: rewards 0 (teleoperation has none),
                                       dones 1 at the last sample only
    mask/train, mask/valid             demo names (bytes): every 10th episode (at least one when there are
                                       two or more) is valid, the others train; rewritten with each episode
    mask/<robot name>                  several robots: that robot's demos (robomimic's filter key)
    data/demo_N/phone/t, phone/msg     (P,)    arrival time [s] and the frame as a trace line (JSON text)
    sessions/<id>                      the whole phone stream of a recording session and every tick time:
                                       what ``replay-episode`` re-runs (the pipeline's state at an episode's
                                       start depends on everything before it)
    incomplete/demo_N                  an episode that was open when the recorder was killed (complete=False),
                                       up to its last flush; outside ``data`` so robomimic readers never see it

Several robots (:meth:`DemoFile.add_robot`, ``record --source zenoh:A --source zenoh:B``) write into one
file through one :class:`RobotChannel` each (its own session log and open episode); their episodes share
one numbering, in the order they began. An ``incomplete/demo_N`` keeps its number: a later recording
continues after it.

How a SIGKILL never corrupts it: while recording, nothing is written into ``demos.hdf5`` in place.
Each open episode (and the session log) is its own HDF5 file in ``demos.hdf5.parts/``, all datasets
created up front and then written in SWMR mode (appends flushed at least every ``flush_period``), so a
killed process leaves it readable up to its last flush. Stopping an episode copies it into a finished
file (``.tmp``, fsync, atomic rename) and then rewrites ``demos.hdf5`` as a small index of external
links to every finished episode (again ``.tmp`` + rename): at every instant the file on disk is either
the previous index or the new one. Closing the recorder (or opening the file again after a crash)
consolidates everything into one self-contained ``demos.hdf5`` (``.tmp`` + rename) and removes the
folder. A second recorder on the same file is refused (a lock file); a full disk is a
:class:`DiskFullError` naming the file; the finished episodes stay intact in both cases.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import glob
import hashlib
import json
import logging
import os
import re
import shutil
import time
import uuid
from dataclasses import dataclass

import numpy as np

from ..errors import TeledexError

log = logging.getLogger(__name__)

STATUS_CODES = {"idle": 0, "tracking": 1, "hold": 2}
_DEMO_RE = re.compile(r"^demo_(\d+)\.h5$")
_PARTIAL_RE = re.compile(r"^demo_(\d+)\.partial\.h5$")
_SESSION_RE = re.compile(r"^session_([0-9a-f]+)\.h5$")
_CONSOLIDATED = "CONSOLIDATED"


class RecordingError(TeledexError):
    """The demonstration file cannot be written (the message names the file and the fix)."""


class FileLockedError(RecordingError):
    """Another process is writing the same demonstration file."""


class DiskFullError(RecordingError, OSError):
    """No space left on the device of the demonstration file."""


def sha256_file(path: str) -> str:
    """Hex sha256 of a file's bytes ("" when it cannot be read)."""
    try:
        with open(path, "rb") as f:
            return hashlib.sha256(f.read()).hexdigest()
    except OSError:
        return ""


@contextlib.contextmanager
def _io(path: str, what: str):
    """Turn OS / HDF5 errors into :class:`RecordingError` subclasses naming ``path`` and the fix."""
    try:
        yield
    except RecordingError:
        raise
    except OSError as exc:
        text = str(exc)
        for name in (exc.filename, exc.filename2, path):  # judge the message, not the path (x.hdf5.lock)
            if name:
                text = text.replace(str(name), "")
        folder = os.path.dirname(os.path.abspath(path))
        if exc.errno == errno.ENOENT and not os.path.isdir(folder):
            raise RecordingError(f"{path}: the folder {folder} does not exist (create it, or choose another "
                                 "--out)") from None
        if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
            raise RecordingError(f"{path}: not allowed to write there while {what} ({exc.strerror}); choose a "
                                 "folder you can write to (--out)") from None
        if exc.errno == errno.ENOSPC or "No space left" in text or "ENOSPC" in text:
            raise DiskFullError(
                f"{path}: no space left on the device while {what}. Every finished episode is intact; the open "
                "one is kept up to its last flush. Free disk space or record to another disk (--out)") from exc
        if "lock" in text.lower():
            raise FileLockedError(
                f"{path} is open for writing in another program (HDF5 file lock) while {what}: close that "
                "program (or h5py session), or record to another --out") from exc
        raise RecordingError(f"{path}: {what} failed: {exc}") from exc


def _fsync_file(path: str) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(path: str) -> None:
    try:
        fd = os.open(path or ".", os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@dataclass(frozen=True)
class EpisodeLayout:
    """Shapes of one episode's datasets.

    Attributes:
        n: Arm joints. m: hand joints (0: no hand). nq, nv: the simulator state's width as nq + nv (MuJoCo qpos /
            qvel; the recorder gives the Robot's sim_state_size as nq; 0: no states).
        cameras: (name, height, width) of each recorded camera.
    """

    n: int
    m: int = 0
    nq: int = 0
    nv: int = 0
    cameras: tuple = ()


@dataclass
class TickRecord:
    """One control tick as stored (see the module docstring for units)."""

    t: float
    joint_pos: np.ndarray
    joint_vel: np.ndarray
    ee_pos: np.ndarray
    ee_quat: np.ndarray
    target_pos: np.ndarray | None
    status: str
    action: np.ndarray
    state: np.ndarray | None = None
    hand_q: np.ndarray | None = None


class _Appender:
    """Buffers rows for a set of resizable datasets and appends them in batches."""

    def __init__(self, group, specs: dict, chunk: int = 256, compression: int = 0):
        import h5py

        self.ds = {}
        self.buf: dict[str, list] = {}
        for name, (shape, dtype) in specs.items():
            kw = {}
            if dtype == "str":
                dtype = h5py.string_dtype()
            if len(shape) == 3:  # images: one frame a chunk, compressed
                kw = {"chunks": (1, *shape)}
                if compression:
                    kw.update(compression="gzip", compression_opts=compression)
            else:
                kw = {"chunks": (chunk, *shape)}
            self.ds[name] = group.create_dataset(name, (0, *shape), maxshape=(None, *shape), dtype=dtype, **kw)
            self.buf[name] = []

    def add(self, name: str, row) -> None:
        self.buf[name].append(row)

    def write(self) -> None:
        for name, rows in self.buf.items():
            if not rows:
                continue
            ds = self.ds[name]
            k = ds.shape[0]
            ds.resize(k + len(rows), axis=0)
            ds[k:] = rows if ds.dtype.kind == "O" else np.asarray(rows, dtype=ds.dtype)
            rows.clear()


class SessionLog:
    """The whole phone stream of one recording session and every tick time (SWMR, appended)."""

    def __init__(self, path: str, session_id: str, env_args: dict, robot_name: str = ""):
        import h5py

        self.path, self.id = path, session_id
        with _io(path, "creating the session log"):
            self.f = h5py.File(path, "w", libver="latest")
            g = self.f.create_group("session")
            g.attrs["id"] = session_id
            g.attrs["env_args"] = json.dumps(env_args)
            if robot_name:
                g.attrs["robot_name"] = robot_name
            g.attrs["created"] = time.strftime("%Y-%m-%dT%H:%M:%S")
            self.ticks = _Appender(g, {"tick_t": ((), "f8")}, chunk=4096)
            self.phone = _Appender(g.create_group("phone"), {"t": ((), "f8"), "tick": ((), "i8"), "msg": ((), "str")},
                                   chunk=512)
            self.f.swmr_mode = True
        self.n_ticks = 0
        self.n_phone = 0

    def add_tick(self, t: float, lines: list[tuple[float, str]]) -> None:
        """Tick number ``n_ticks`` at ``t`` [s], after feeding ``lines`` ((t, trace line JSON)) to the pipeline."""
        for tl, text in lines:
            self.phone.add("t", tl)
            self.phone.add("tick", self.n_ticks)
            self.phone.add("msg", text)
            self.n_phone += 1
        self.ticks.add("tick_t", t)
        self.n_ticks += 1

    def flush(self) -> None:
        with _io(self.path, "writing the session log"):
            self.ticks.write()
            self.phone.write()
            self.f.flush()

    def close(self) -> None:
        if self.f is None:
            return
        try:
            self.flush()
        finally:
            self.f.close()
            self.f = None


class EpisodeWriter:
    """One open episode, written incrementally into ``parts/demo_N.partial.h5`` in SWMR mode.

    Use :meth:`DemoFile.begin` to make one; :meth:`DemoFile.keep` / :meth:`DemoFile.discard` to end it.
    """

    def __init__(self, path: str, index: int, layout: EpisodeLayout, attrs: dict, compression: int,
                 flush_period: float):
        import h5py

        self.path, self.index, self.layout = path, index, layout
        self.flush_period = flush_period
        self.num_samples = 0
        self.num_phone = 0
        self._last_flush = time.monotonic()
        self._last_flush_t: float | None = None
        with _io(path, "creating the episode"):
            self.f = h5py.File(path, "w", libver="latest")
            g = self.f.create_group(f"data/demo_{index}")
            for k, v in attrs.items():
                g.attrs[k] = v
            g.attrs["complete"] = False
            L = layout
            specs = {
                "obs/t": ((), "f8"), "obs/joint_pos": ((L.n,), "f8"), "obs/joint_vel": ((L.n,), "f8"),
                "obs/ee_pos": ((3,), "f8"), "obs/ee_quat": ((4,), "f8"), "obs/target_pos": ((3,), "f8"),
                "obs/status": ((), "i1"), "actions": ((L.n + L.m,), "f8"),
            }
            if L.m:
                specs["obs/hand_q"] = ((L.m,), "f8")
            if L.nq + L.nv:
                specs["states"] = ((L.nq + L.nv,), "f8")
            self.ticks = _Appender(g, specs)
            self.phone = _Appender(g, {"phone/t": ((), "f8"), "phone/msg": ((), "str")}, chunk=256)
            self.images = {}
            for name, h, w in L.cameras:
                self.images[name] = _Appender(g, {f"obs/{name}_image": ((h, w, 3), "u1"), f"obs/{name}_t": ((), "f8")},
                                              compression=compression)
            g["obs/status"].attrs["codes"] = json.dumps(STATUS_CODES)
            self.f.swmr_mode = True
        self.group_name = g.name

    def add_tick(self, r: TickRecord) -> None:
        """Append one control tick (buffered; written at the next :meth:`maybe_flush`)."""
        a = self.ticks
        a.add("obs/t", r.t)
        a.add("obs/joint_pos", r.joint_pos)
        a.add("obs/joint_vel", r.joint_vel)
        a.add("obs/ee_pos", r.ee_pos)
        a.add("obs/ee_quat", r.ee_quat)
        a.add("obs/target_pos", np.full(3, np.nan) if r.target_pos is None else r.target_pos)
        a.add("obs/status", STATUS_CODES[r.status])
        a.add("actions", r.action)
        if self.layout.m:
            a.add("obs/hand_q", r.hand_q)
        if "states" in a.ds:
            a.add("states", r.state)
        self.num_samples += 1
        if self._last_flush_t is None:
            self._last_flush_t = r.t

    def add_phone(self, t: float, text: str) -> None:
        """Append one phone frame or connection event: arrival time [s] and its trace line (JSON)."""
        self.phone.add("phone/t", t)
        self.phone.add("phone/msg", text)
        self.num_phone += 1

    def add_image(self, camera: str, t: float, image: np.ndarray) -> None:
        """Append one camera frame (H, W, 3) uint8 taken at ``t`` [s]."""
        ap = self.images[camera]
        ap.add(f"obs/{camera}_image", image)
        ap.add(f"obs/{camera}_t", t)

    def due(self, t: float) -> bool:
        """True when the last flush is ``flush_period`` old, in tick time or wall time."""
        return (time.monotonic() - self._last_flush >= self.flush_period
                or (self._last_flush_t is not None and t - self._last_flush_t >= self.flush_period))

    def flush(self, t: float | None = None) -> None:
        """Write the buffered rows and flush the file (a SIGKILL after this keeps them)."""
        with _io(self.path, "writing the open episode"):
            self.ticks.write()
            self.phone.write()
            for ap in self.images.values():
                ap.write()
            self.f.flush()
        self._last_flush = time.monotonic()
        self._last_flush_t = t

    def close(self) -> None:
        if self.f is not None:
            try:
                self.flush()
            finally:
                self.f.close()
                self.f = None


def _add_rewards_dones(g, n: int) -> None:
    """robomimic's ``rewards`` (zeros) and ``dones`` (1 at the last sample) of an episode of ``n`` samples."""
    done = np.zeros(n, dtype="u1")
    if n:
        done[-1] = 1
    for key, value in (("rewards", np.zeros(n)), ("dones", done)):
        if key in g:
            del g[key]
        g.create_dataset(key, data=value)


def _write_mask(f, names, robots: dict | None = None) -> None:
    """robomimic's ``mask/train`` and ``mask/valid`` (demo names as bytes): every 10th demo is valid (at
    least one when there are two or more), the rest train; and, in a file of several robots, one filter
    key per robot, ``mask/<robot name>`` (``robots``: name -> its demo names)."""
    names = sorted(names, key=lambda d: int(d.split("_")[1]))
    valid = [d for k, d in enumerate(names) if k % 10 == 9]
    if not valid and len(names) >= 2:
        valid = [names[-1]]
    train = [d for d in names if d not in valid]
    if "mask" in f:
        del f["mask"]
    m = f.create_group("mask")
    m.create_dataset("train", data=np.array(train, dtype="S16"))
    m.create_dataset("valid", data=np.array(valid, dtype="S16"))
    for robot, demos in sorted((robots or {}).items()):
        m.create_dataset(robot, data=np.array(sorted(demos, key=_demo_key), dtype="S16"))


def _text_attr(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def _write_summary(f, data, env_args) -> None:
    """``data``'s attributes (``total`` samples, ``env_args``; with named robots ``robots``: JSON name ->
    env_args) and the masks, from the episodes in ``data``."""
    total = 0
    robots: dict[str, list[str]] = {}
    robot_env: dict[str, dict] = {}
    for d in data:
        a = data[d].attrs
        total += int(a.get("num_samples", 0))
        name = _text_attr(a.get("robot_name", ""))
        if name:
            robots.setdefault(name, []).append(d)
            if "env_args" in a:
                robot_env[name] = json.loads(_text_attr(a["env_args"]))
    data.attrs["total"] = total
    if env_args is not None:
        data.attrs["env_args"] = env_args if isinstance(env_args, (str, bytes)) else json.dumps(env_args)
    if robot_env:
        data.attrs["robots"] = json.dumps(robot_env)
    _write_mask(f, list(data), robots)


def _copy_group(src, dst_parent, name: str, attrs: dict | None = None) -> None:
    """Copy an HDF5 group (following external links) to ``dst_parent[name]``, then set ``attrs``."""
    src.file.copy(src, dst_parent, name=name, expand_external=True)
    if attrs:
        for k, v in attrs.items():
            dst_parent[name].attrs[k] = v


def _open_read(path: str):
    """Open an HDF5 file read-only; a file left open for write by a killed SWMR writer is read in SWMR mode."""
    import h5py

    if not os.path.isfile(path):
        raise RecordingError(f"{path}: no such file" if not os.path.isdir(path) else f"{path} is a folder, "
                             "not a recording (.hdf5)")
    try:
        return h5py.File(path, "r")
    except OSError:
        try:
            return h5py.File(path, "r", swmr=True)
        except OSError as exc:
            raise RecordingError(f"{path} is not an HDF5 recording ({str(exc).split('(')[-1].rstrip(')')})") from None


#: a robot's name in a shared recording: robomimic's filter key ``mask/<name>`` lists its episodes
ROBOT_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_-]{0,31}$")
_RESERVED_NAMES = ("train", "valid")


def check_robot_name(name: str) -> str:
    """A robot's name for a shared recording (``mask/<name>``, the ``robot_name`` attribute), checked."""
    if not ROBOT_NAME_RE.match(name) or name in _RESERVED_NAMES:
        from ..errors import ConfigError

        raise ConfigError("robot name", name, "a letter then up to 31 letters, digits, '_' or '-' (not train or "
                          "valid: those are robomimic's own masks)")
    return name


class RobotChannel:
    """One robot's share of a :class:`DemoFile`: its own session log and its own open episode.

    A file recorded from several robots has one channel per robot (:meth:`DemoFile.add_robot`); the
    episodes of all of them share one numbering (``data/demo_N``) and each carries ``robot_name``.
    The :class:`~teledex_rt.record.session.Recorder` writes through a channel exactly as through a
    one-robot :class:`DemoFile` (``begin``, ``keep``, ``discard``, ``episode``, ``session``, ``close``).
    """

    def __init__(self, owner: "DemoFile", name: str, env_args: dict, layout: EpisodeLayout):
        self.owner, self.name, self.env_args, self.layout = owner, name, env_args, layout
        self.path = owner.path
        self.episode: EpisodeWriter | None = None
        self.session_id = uuid.uuid4().hex[:12]
        self.session = SessionLog(os.path.join(owner.parts, f"session_{self.session_id}.h5"), self.session_id,
                                  env_args, name)

    def begin(self, attrs: dict) -> EpisodeWriter:
        """Open the next episode ``demo_N`` of the file for this robot, with these attributes."""
        if self.episode is not None:
            raise RecordingError(f"{self.path}: an episode is already open (demo_{self.episode.index})")
        o = self.owner
        attrs = {**attrs, "session": self.session_id, "env_args": json.dumps(self.env_args)}
        if self.name:
            attrs["robot_name"] = self.name
        with o._mutex:
            i = o.next_index
            o.next_index += 1
        try:
            self.episode = EpisodeWriter(os.path.join(o.parts, f"demo_{i}.partial.h5"), i, self.layout, attrs,
                                         o.compression, o.flush_period)
        except BaseException:
            with o._mutex:
                if o.next_index == i + 1:
                    o.next_index = i
            raise
        log.info("episode demo_%d started%s", i, f" ({self.name})" if self.name else "")
        return self.episode

    def keep(self, attrs: dict | None = None) -> int:
        """Finish the open episode: it becomes ``data/demo_N`` (complete) in the file, with ``attrs`` added
        (e.g. the achieved camera rate). Returns N."""
        import h5py

        ep = self._take()
        ep.close()
        self.session.flush()
        o = self.owner
        final = os.path.join(o.parts, f"demo_{ep.index}.h5")
        tmp = final + ".tmp"
        with _io(final, "finishing the episode"):
            with _open_read(ep.path) as src, h5py.File(tmp, "w") as dst:
                g = src[ep.group_name]
                _copy_group(g, dst.require_group("data"), g.name.split("/")[-1],
                            {"num_samples": ep.num_samples, "complete": True, **(attrs or {})})
                _add_rewards_dones(dst["data"][g.name.split("/")[-1]], ep.num_samples)
            _fsync_file(tmp)
            os.replace(tmp, final)
            _fsync_dir(o.parts)
            os.unlink(ep.path)
        with o._mutex:
            o.finished.append(ep.index)
            o._write_index()
        log.info("episode demo_%d kept: %d samples", ep.index, ep.num_samples)
        return ep.index

    def discard(self) -> int:
        """Drop the open episode (nothing of it reaches the file). Returns its number (reused next, unless
        another robot's episode began since)."""
        ep = self._take()
        try:
            ep.f.close()
        finally:
            ep.f = None
            with contextlib.suppress(OSError):
                os.unlink(ep.path)
            with self.owner._mutex:
                if self.owner.next_index == ep.index + 1:
                    self.owner.next_index = ep.index
        log.info("episode demo_%d discarded", ep.index)
        return ep.index

    def _take(self) -> EpisodeWriter:
        if self.episode is None:
            raise RecordingError(f"{self.path}: no episode is open")
        ep, self.episode = self.episode, None
        return ep

    def close(self) -> None:
        """This robot is done: an episode still open is kept as ``incomplete/demo_N`` when the file is
        closed; the session log is closed. The file stays open for the other robots."""
        if self.session.f is None:
            return
        if self.episode is not None:
            self.episode.close()
            self.episode = None
        self.session.close()


class DemoFile:
    """A robomimic demonstration file being recorded. See the module docstring for the scheme.

    It is also the channel of its first robot (``begin``, ``keep``, ``discard``, ``episode``, ``session``
    act on it); :meth:`add_robot` adds another robot recording into the same file.

    Args:
        path: The .hdf5 file (created, or appended to: its episodes are kept and numbering continues).
        env_args: JSON-able environment description stored as ``data.attrs["env_args"]``.
        layout: Dataset shapes of every episode.
        compression: gzip level of images, 0..9.
        flush_period: The open episode is flushed at least this often [s].
        name: The first robot's name in a file shared by several robots ("" alone: no ``robot_name``).

    Raises:
        FileLockedError: another recorder holds the file.
        RecordingError: the folder cannot be written, or the existing file is not HDF5.
    """

    def __init__(self, path: str | os.PathLike, env_args: dict, layout: EpisodeLayout, compression: int = 4,
                 flush_period: float = 0.5, name: str = ""):
        import threading

        if name:
            check_robot_name(name)
        self.path = os.path.abspath(os.fspath(path))
        self.parts = self.path + ".parts"
        self.env_args = env_args
        self.layout = layout
        self.compression = compression
        self.flush_period = flush_period
        self._mutex = threading.RLock()  # numbering and the index, shared by the robots' threads
        self._lock_fd = self._lock()
        self.finished: list[int] = []
        self.base_demos: list[str] = []
        self.robots: list[RobotChannel] = []
        try:
            recover(self.path, _locked=True)
            with _io(self.parts, "creating the parts folder"):
                os.makedirs(self.parts, exist_ok=False)
            used: list[str] = []
            if os.path.exists(self.path):
                with _io(self.path, "reading the existing file"):
                    with _open_read(self.path) as f:
                        self.base_demos = sorted(f["data"].keys(), key=_demo_key) if "data" in f else []
                        used = list(f["incomplete"].keys()) if "incomplete" in f else []
                os.replace(self.path, os.path.join(self.parts, "base.h5"))
            # an incomplete episode's number is taken too: no data/demo_N beside an incomplete/demo_N
            self.next_index = 1 + max([_demo_key(d) for d in self.base_demos + used], default=-1)
            self.robots.append(RobotChannel(self, name, env_args, layout))
            self._write_index()
        except BaseException:
            try:  # a start that failed before anything of ours is in it leaves no folder behind
                if os.path.isdir(self.parts) and not os.listdir(self.parts):
                    os.rmdir(self.parts)
            except OSError:
                pass
            self._unlock()
            raise

    def add_robot(self, name: str, env_args: dict, layout: EpisodeLayout) -> RobotChannel:
        """Another robot recording into this file: its channel (own session log, own open episode).
        Every robot of a shared file has a distinct name (the first one's is ``name`` at construction)."""
        check_robot_name(name)
        taken = [r.name for r in self.robots]
        if "" in taken:
            raise RecordingError(f"{self.path}: give the first robot a name too (DemoFile(..., name=...)) to "
                                 "record several robots into one file")
        if name in taken:
            raise RecordingError(f"{self.path}: a robot named {name!r} is recording into it already; each robot "
                                 "needs its own name")
        with self._mutex:
            ch = RobotChannel(self, name, env_args, layout)
            self.robots.append(ch)
        return ch

    # ---------------------------------------------------------------- the first robot's channel
    @property
    def episode(self) -> EpisodeWriter | None:
        return self.robots[0].episode

    @property
    def session(self) -> SessionLog:
        return self.robots[0].session

    @property
    def session_id(self) -> str:
        return self.robots[0].session_id

    def begin(self, attrs: dict) -> EpisodeWriter:
        """Open episode ``demo_<next_index>`` with these attributes (task, model_file, ...)."""
        return self.robots[0].begin(attrs)

    def keep(self, attrs: dict | None = None) -> int:
        """Finish the open episode: it becomes ``data/demo_N`` (complete) in the file, with ``attrs`` added
        (e.g. the achieved camera rate). Returns N."""
        return self.robots[0].keep(attrs)

    def discard(self) -> int:
        """Drop the open episode (nothing of it reaches the file). Returns its number (reused next)."""
        return self.robots[0].discard()

    # ---------------------------------------------------------------- locking
    def _lock(self) -> int:
        lock = self.path + ".lock"
        with _io(lock, "creating the lock file"):
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                holder = os.read(fd, 64).decode(errors="replace").strip() or "unknown"
            finally:
                os.close(fd)
            raise FileLockedError(
                f"{self.path} is being recorded by another process (pid {holder}, lock file {lock}); "
                "stop that recorder or choose another --out") from None
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        return fd

    def _unlock(self) -> None:
        if self._lock_fd is not None:
            try:
                os.unlink(self.path + ".lock")
            except OSError:
                pass
            os.close(self._lock_fd)
            self._lock_fd = None

    # ---------------------------------------------------------------- the index
    def _write_index(self) -> None:
        """Rewrite ``demos.hdf5`` as links to every finished episode (.tmp + atomic rename)."""
        import h5py

        tmp = self.path + ".tmp"
        rel = os.path.basename(self.parts)
        with _io(self.path, "updating the episode index"):
            with h5py.File(tmp, "w") as f:
                g = f.create_group("data")
                for d in self.base_demos:
                    g[d] = h5py.ExternalLink(f"{rel}/base.h5", f"/data/{d}")
                for i in self.finished:
                    g[f"demo_{i}"] = h5py.ExternalLink(f"{rel}/demo_{i}.h5", f"/data/demo_{i}")
                _write_summary(f, g, self.env_args)
            _fsync_file(tmp)
            os.replace(tmp, self.path)
            _fsync_dir(os.path.dirname(self.path))

    def close(self) -> None:
        """End the recording: an episode still open is kept as ``incomplete/demo_N``; then everything is
        consolidated into one self-contained file and the lock is released."""
        try:
            for r in self.robots:  # an open episode at a clean exit is kept as incomplete
                r.close()
            recover(self.path, _locked=True)
        finally:
            self._unlock()

    def __enter__(self) -> "DemoFile":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _demo_key(name: str) -> int:
    try:
        return int(name.rsplit("_", 1)[1])
    except (IndexError, ValueError):
        return -1


def _remove_parts(parts: str) -> None:
    """Remove a consolidated (or empty) parts folder: renamed away first (atomic), so a kill during the
    removal never leaves a half-emptied folder that a later recovery would take for the recording."""
    trash = f"{parts}.removing-{os.getpid()}"
    os.rename(parts, trash)
    _fsync_dir(os.path.dirname(parts))
    shutil.rmtree(trash, ignore_errors=True)


def _is_index(path: str) -> bool:
    """True when ``path`` is a recorder's index (its episodes are external links into the parts folder)."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            data = f.get("data")
            if data is None or not len(data):
                return "data" in f and not any(k for k in f if k not in ("data", "mask"))
            return all(isinstance(data.get(k, getlink=True), h5py.ExternalLink) for k in data)
    except OSError:
        return False


def _write_consolidated(out, path: str, parts: str, base: str, finished: list[int], partial: list[int],
                        sessions: list[str]) -> None:
    """Into the new file ``out``: the base file's groups, each finished episode's part as ``data/demo_N``,
    each open one (not also finished) as ``incomplete/demo_N`` up to its last flush, every session log,
    then the summary attributes. An open episode's part or a session log that cannot be read is named in
    the log and left out; a finished episode's raises (nothing is consolidated without it). The parts
    are only read."""
    env_args = None
    data = out.create_group("data")
    if os.path.exists(base):
        with _open_read(base) as b:
            for key in ("data", "sessions", "incomplete"):
                if key not in b:
                    continue
                dst = out.require_group(key)
                for d in b[key]:
                    _copy_group(b[key][d], dst, d)
            env_args = b["data"].attrs.get("env_args") if "data" in b else None
    for i in finished:
        with _open_read(os.path.join(parts, f"demo_{i}.h5")) as f:
            _copy_group(f[f"data/demo_{i}"], data, f"demo_{i}")
            env_args = f[f"data/demo_{i}"].attrs.get("env_args", env_args)
    for i in partial:
        if i in finished:
            continue
        p = os.path.join(parts, f"demo_{i}.partial.h5")
        try:
            with _open_read(p) as f:
                g = f[f"data/demo_{i}"]
                n = int(g["obs/t"].shape[0])
                _copy_group(g, out.require_group("incomplete"), f"demo_{i}",
                            {"num_samples": n, "complete": False, "recovered": True})
                _add_rewards_dones(out["incomplete"][f"demo_{i}"], n)
            log.warning("%s: episode demo_%d was open when the recorder stopped: kept as incomplete/demo_%d "
                        "(%d samples, up to its last flush)", path, i, i, n)
        except (OSError, KeyError) as exc:
            log.warning("%s: the open episode demo_%d could not be read (%s); dropped", path, i, exc)
    for s in sessions:
        try:
            with _open_read(os.path.join(parts, s)) as f:
                _copy_group(f["session"], out.require_group("sessions"), s[8:-3])
        except (OSError, KeyError) as exc:
            log.warning("%s: session log %s could not be read (%s); replay-episode will not work for "
                        "its episodes", path, s, exc)
    _write_summary(out, data, env_args)


def recover(path: str | os.PathLike, _locked: bool = False) -> bool:
    """Consolidate ``path`` and its ``.parts`` folder into one self-contained file (after a crash or a
    clean stop). Finished episodes become ``data/demo_N``; an episode that was open becomes
    ``incomplete/demo_N`` (``complete=False``, up to its last flush); session logs become ``sessions/<id>``.

    Returns:
        True when there was something to consolidate.

    Raises:
        FileLockedError: a recorder is running on it (unless called by that recorder).
    """
    import h5py

    path = os.path.abspath(os.fspath(path))
    parts = path + ".parts"
    for old in glob.glob(glob.escape(parts) + ".removing-*"):  # a removal a kill interrupted: finish it
        shutil.rmtree(old, ignore_errors=True)
    if not os.path.isdir(parts):
        return False
    if not _locked:  # take the lock to make sure no recorder is writing
        probe = DemoFile.__new__(DemoFile)
        probe.path = path
        probe._lock_fd = DemoFile._lock(probe)
        try:
            return recover(path, _locked=True)
        finally:
            DemoFile._unlock(probe)
    names = sorted(os.listdir(parts))
    if _CONSOLIDATED in names:  # the consolidated file is in place already: only the folder is left
        _remove_parts(parts)
        return True
    ours = [n for n in names if n == "base.h5" or _DEMO_RE.match(n) or _PARTIAL_RE.match(n) or _SESSION_RE.match(n)]
    if not ours:  # nothing of a recording in it (a start that failed): the file, if any, is left as it is
        _remove_parts(parts)
        return False
    finished = sorted(int(m.group(1)) for n in names if (m := _DEMO_RE.match(n)))
    partial = sorted(int(m.group(1)) for n in names if (m := _PARTIAL_RE.match(n)))
    sessions = [n for n in names if _SESSION_RE.match(n)]
    base = os.path.join(parts, "base.h5")
    if not os.path.exists(base) and os.path.exists(path) and not _is_index(path):
        base = path  # the file was never moved aside (killed before): it is the base, kept whole
    tmp = path + ".tmp"
    with _io(path, "consolidating the recording"):
        with h5py.File(tmp, "w") as out:
            _write_consolidated(out, path, parts, base, finished, partial, sessions)
        _fsync_file(tmp)
        os.replace(tmp, path)
        _fsync_dir(os.path.dirname(path))
        open(os.path.join(parts, _CONSOLIDATED), "w").close()
        _remove_parts(parts)
    log.info("%s: consolidated %d episodes", path, len(finished))
    return True
