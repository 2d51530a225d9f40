"""``replay-episode``: re-run a recorded session's phone stream through a fresh pipeline into MuJoCo.

The pipeline's state when an episode starts depends on everything the phone sent
since the recording began, so the replay feeds the session's whole stream
(``sessions/<id>``), each frame before the very tick it reached live, ticks at the
recorded tick times, and compares the episode's ticks with what was recorded. In
simulation the result is bit-identical: every difference is exactly 0.
"""

from __future__ import annotations

import json
import logging
import os
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .episodes import RecordingError, _open_read, sha256_file
from .session import parse_lines

log = logging.getLogger(__name__)

COMPARED = ("actions", "states", "obs/joint_pos", "obs/joint_vel", "obs/ee_pos", "obs/ee_quat", "obs/target_pos",
            "obs/hand_q")
#: what a real arm measured (recorded with --driver franka): compared with the replay's MuJoCo, reported apart
MEASURED = ("states", "obs/joint_pos", "obs/joint_vel")


@dataclass(frozen=True)
class ReplayReport:
    """How far the replay is from the recording.

    Attributes:
        episode: The demo number. samples: ticks compared.
        max_abs: Largest absolute difference per dataset [rad, m, ...] (NaN where both are NaN counts as equal).
        status_mismatches: Ticks whose supervisor status differs.
        config_changed: The controller or filter file differs from the recorded sha256 (the replay then
            cannot be expected to match).
        measured: For an episode recorded on a real arm: largest difference between what the arm
            measured and the replay's MuJoCo robot, per dataset (the tracking of the real servo vs the
            simulated one; not part of ``exact``). Empty for a simulated recording.
    """

    episode: int
    samples: int
    max_abs: dict
    status_mismatches: int
    config_changed: bool
    measured: dict = None

    @property
    def exact(self) -> bool:
        return self.status_mismatches == 0 and all(v == 0.0 for v in self.max_abs.values())

    def text(self) -> str:
        diffs = ", ".join(f"{k} {v:.3g}" for k, v in self.max_abs.items())
        verdict = "exact match" if self.exact else "DIFFERS"
        warn = " (controller or filter file changed since recording)" if self.config_changed else ""
        text = (f"demo_{self.episode}: {self.samples} ticks replayed: {verdict}{warn}; max |difference|: {diffs}; "
                f"status mismatches {self.status_mismatches}")
        if self.measured:
            text += "; measured on the robot vs the replay's MuJoCo: " + ", ".join(
                f"{k} {v:.3g}" for k, v in self.measured.items())
        return text


def _maxdiff(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        return float("inf")
    both = np.isnan(a) & np.isnan(b)
    d = np.where(both, 0.0, np.abs(a - b))
    return float(np.nan_to_num(d, nan=np.inf).max()) if d.size else 0.0


class _EpisodeLog(NamedTuple):
    """What a replay needs of one episode: its env_args, where it starts in its session (tick) and how
    long it is (ticks), its recorded columns and statuses, and its session's tick times and phone lines."""

    env: dict
    tick_start: int
    ticks: int
    recorded: dict
    status: np.ndarray
    tick_t: np.ndarray
    phone_t: np.ndarray
    phone_tick: np.ndarray
    phone_msg: np.ndarray


def _episode_log(path: str, episode: int) -> _EpisodeLog:
    """Read ``data/demo_<episode>`` (or ``incomplete/demo_<episode>``) of ``path`` and its session log
    (never writes; a file its recorder did not close is refused, naming ``teledex-rt recover``)."""
    if os.path.isdir(os.path.abspath(path) + ".parts"):  # a read never writes: consolidating is asked for
        raise RecordingError(f"{path} was not closed by its recorder (killed, or still recording): run "
                             f"`teledex-rt recover {path}` first (every finished episode is kept), or let the next "
                             "`record` on it do so")
    with _open_read(path) as f:
        name = f"data/demo_{episode}" if f"data/demo_{episode}" in f else f"incomplete/demo_{episode}"
        if name not in f:
            have = sorted(f["data"].keys()) if "data" in f else []
            raise RecordingError(f"{path}: no episode demo_{episode}; it has: {', '.join(have) or 'none'}")
        g = f[name]
        sid = g.attrs["session"]
        if isinstance(sid, bytes):
            sid = sid.decode()
        if f"sessions/{sid}" not in f:
            raise RecordingError(f"{path}: the session log sessions/{sid} of demo_{episode} is missing; "
                                 "replay needs the whole stream of its recording session")
        env = json.loads(g.attrs["env_args"])["env_kwargs"]
        k0 = int(g.attrs["tick_start"])
        n = int(g.attrs["num_samples"])
        rec = {k: g[k][()] for k in COMPARED if k in g}
        status = g["obs/status"][()]
        s = f[f"sessions/{sid}"]
        tick_t = s["tick_t"][()]
        pt = s["phone/t"][()]
        ptick = s["phone/tick"][()]
        msgs = s["phone/msg"].asstr()[()]
    return _EpisodeLog(env, k0, n, rec, status, tick_t, pt, ptick, msgs)


def replay_episode(path: str | os.PathLike, episode: int, video: str | None = None) -> ReplayReport:
    """Replay ``data/demo_<episode>`` of ``path`` (or ``incomplete/demo_<episode>``) and compare
    (``video``: also an MP4 of the replayed episode's MuJoCo scene).

    Raises:
        RecordingError: no such episode, or its session log is missing.
        ConfigError: ``video`` exists (never overwritten), is not ``.mp4``, or its folder does not exist.
    """
    from ..config import ControllerConfig
    from ..filter import FilterConfig
    from ..pipeline import Pipeline
    from ..sim import sim_robot

    if video:
        from ..video import video_path

        video_path(video)  # refused before any work (a video is never overwritten)
    log_ = _episode_log(os.fspath(path), episode)
    env, k0, n, rec, status = log_.env, log_.tick_start, log_.ticks, log_.recorded, log_.status
    tick_t, pt, ptick, msgs = log_.tick_t, log_.phone_t, log_.phone_tick, log_.phone_msg
    changed = (sha256_file(env["controller_file"]) != env["controller_sha256"]
               or sha256_file(env["filter_file"]) != env["filter_sha256"])
    if changed:
        log.warning("the controller or filter file changed since demo_%d was recorded", episode)
    if k0 + n > len(tick_t):
        raise RecordingError(f"{path}: the session log of demo_{episode} ends at tick {len(tick_t)}, "
                             f"before the episode's end (tick {k0 + n})")
    pipe = Pipeline(ControllerConfig.load(env["controller_file"]), FilterConfig.load(env["filter_file"]),
                    rate=env["rate"])
    q_start = env.get("q_start")  # a real arm: the pipeline started where the robot was
    if q_start is not None:
        pipe.reset(np.asarray(q_start, float))
    robot = sim_robot(pipe.config, pipe.dt, start=q_start)
    items = parse_lines(list(zip(pt.tolist(), msgs)))
    out = {k: [] for k in rec}
    out_status = []
    codes = {"idle": 0, "tracking": 1, "hold": 2}
    j = 0
    movie = None
    if video:
        from ..video import SceneVideo

        try:
            movie = SceneVideo(video, robot)
        except BaseException:
            robot.disconnect()
            raise
    try:
        for k in range(k0 + n):
            j0 = j
            while j < len(items) and ptick[j] <= k:
                j += 1
            pipe.feed_many(items[j0:j])  # as the live loop did: the tick's items, one target
            tick = pipe.tick(float(tick_t[k]))
            robot.send_command(*tick.robot_command())
            if k < k0:
                continue
            if movie is not None:
                if tick.target_pos is not None:
                    robot.set_target(tick.target_pos, tick.ee_quat)
                movie.tick(tick.t)
            st = robot.read_state()
            q_cmd, _ = tick.robot_command()
            row = {"actions": q_cmd, "states": robot.sim_state(),
                   "obs/joint_pos": st.q[:pipe.model.n], "obs/joint_vel": st.dq[:pipe.model.n],
                   "obs/ee_pos": tick.ee_pos, "obs/ee_quat": tick.ee_quat,
                   "obs/target_pos": np.full(3, np.nan) if tick.target_pos is None else tick.target_pos,
                   "obs/hand_q": tick.hand_q}
            for key in out:
                out[key].append(np.array(row[key], dtype=float))
            out_status.append(codes[tick.status.value])
    finally:
        if movie is not None:
            movie.close()
        robot.disconnect()
    max_abs = {k: _maxdiff(np.array(v), rec[k]) for k, v in out.items()}
    mism = int((np.array(out_status) != status).sum())
    measured = {}
    if env.get("driver", "sim") != "sim":  # recorded on a real arm: its measured state is not MuJoCo's
        measured = {k: max_abs.pop(k) for k in MEASURED if k in max_abs}
    return ReplayReport(episode, n, max_abs, mism, changed, measured)
