"""Export a demonstration file to a LeRobot dataset (optional extra ``lerobot``; written against lerobot 0.4.4).

Each ``data/demo_N`` becomes one LeRobot episode, resampled to ``fps`` on the tick times:
``observation.state`` = measured joints (+ hand command), ``action`` = commanded joints (+ hand),
``observation.ee_pos`` [m], and ``observation.images.<camera>`` (the latest frame at or before each
sample) when images were recorded; the episode's ``task`` text is the LeRobot task.
"""

from __future__ import annotations

import json
import os

import numpy as np

from .episodes import RecordingError, _open_read


def _require_lerobot():
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
    except ImportError as exc:
        raise RecordingError(
            f"export --to lerobot needs the lerobot package ({exc}); install it with "
            "pip install 'teledex-rt[lerobot]' (tested with lerobot 0.4.4)") from None
    return LeRobotDataset


def export_lerobot(path: str | os.PathLike, out: str | os.PathLike, repo_id: str = "local/teledex",
                   fps: float = 30.0) -> str:
    """Write ``path``'s complete episodes as a LeRobot dataset in folder ``out`` (must not exist).

    Returns:
        A one-line summary.

    Raises:
        RecordingError: lerobot missing (the message names the extra), no episodes, ``out`` exists.
    """
    out = os.fspath(out)
    if os.path.exists(out):  # before anything else: an existing folder (or file) is never written into
        raise RecordingError(f"--out {out} exists; LeRobot creates the dataset folder itself: choose a new one "
                             "(nothing is ever written into an existing one)")
    LeRobotDataset = _require_lerobot()
    if not 1 <= fps <= 500:
        raise RecordingError(f"--fps {fps} is invalid; allowed: [1, 500]")
    fps_i = int(round(fps))
    with _open_read(path) as f:
        demos = sorted((k for k in f.get("data", {}) if f[f"data/{k}"].attrs.get("complete", False)),
                       key=lambda k: int(k.split("_")[1]))
        if not demos:
            raise RecordingError(f"{path}: no complete episodes to export")
        env = json.loads(f["data"].attrs["env_args"])["env_kwargs"]
        g0 = f[f"data/{demos[0]}"]
        names = list(env["joints"]) + list(env.get("hand_joints", []))
        n_act = g0["actions"].shape[1]
        state0 = _state(g0)
        cams = sorted(k[:-6] for k in g0["obs"].keys() if k.endswith("_image"))
        features = {
            "observation.state": {"dtype": "float32", "shape": (state0.shape[1],), "names": names[:state0.shape[1]]},
            "action": {"dtype": "float32", "shape": (n_act,), "names": names[:n_act]},
            "observation.ee_pos": {"dtype": "float32", "shape": (3,), "names": ["x", "y", "z"]},
        }
        for c in cams:
            h, w = g0[f"obs/{c}_image"].shape[1:3]
            features[f"observation.images.{c}"] = {"dtype": "image", "shape": (h, w, 3),
                                                   "names": ["height", "width", "channels"]}
        ds = LeRobotDataset.create(repo_id=repo_id, fps=fps_i, features=features, root=out,
                                   robot_type=env.get("robot", ""), use_videos=False)
        frames = 0
        for d in demos:
            g = f[f"data/{d}"]
            t = g["obs/t"][()]
            idx = np.searchsorted(t, np.arange(t[0], t[-1] + 1e-9, 1.0 / fps_i))
            idx = np.minimum(idx, len(t) - 1)
            state, act, ee = _state(g), g["actions"][()], g["obs/ee_pos"][()]
            task = g.attrs.get("task", "") or "teleoperation"
            imgs = {c: (g[f"obs/{c}_t"][()], g[f"obs/{c}_image"]) for c in cams}
            for i in idx:
                fr = {"observation.state": state[i].astype(np.float32), "action": act[i].astype(np.float32),
                      "observation.ee_pos": ee[i].astype(np.float32), "task": task}
                for c, (ct, ci) in imgs.items():
                    k = max(0, int(np.searchsorted(ct, t[i], side="right")) - 1)
                    fr[f"observation.images.{c}"] = ci[k]
                ds.add_frame(fr)
                frames += 1
            ds.save_episode()
        if hasattr(ds, "finalize"):
            ds.finalize()
    return f"{len(demos)} episodes, {frames} frames at {fps_i} fps written as a LeRobot dataset to {out}"


def _state(g) -> np.ndarray:
    s = g["obs/joint_pos"][()]
    return np.concatenate([s, g["obs/hand_q"][()]], axis=1) if "obs/hand_q" in g else s
