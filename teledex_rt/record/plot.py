"""A picture of one recorded episode: EE path (xyz vs time, and top view) and a camera frame."""

from __future__ import annotations

import os

import numpy as np

from .episodes import RecordingError, _open_read


def plot_episode(path: str | os.PathLike, episode: int, out_png: str | os.PathLike, camera: str | None = None) -> str:
    """Write a PNG of ``data/demo_<episode>``: EE position [m] and reference vs time, the path seen from
    above, and (when images were recorded) the frame of each camera (or only ``camera``) at mid-episode.

    Returns:
        The PNG path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with _open_read(path) as f:
        name = f"data/demo_{episode}"
        if name not in f:
            raise RecordingError(f"{path}: no episode demo_{episode}")
        g = f[name]
        t = g["obs/t"][()]
        ee = g["obs/ee_pos"][()]
        ref = g["obs/target_pos"][()]
        status = g["obs/status"][()]
        task = g.attrs.get("task", "")
        cams = sorted(k[:-6] for k in g["obs"].keys() if k.endswith("_image"))
        if camera is not None:
            cams = [camera]
        images = []
        for cam in cams:
            ds = g[f"obs/{cam}_image"]
            if ds.shape[0]:
                k = int(np.searchsorted(g[f"obs/{cam}_t"][()], t[0] + 0.5 * (t[-1] - t[0])))
                k = min(k, ds.shape[0] - 1)
                images.append((cam, ds[k], float(g[f"obs/{cam}_t"][k] - t[0])))
    t = t - t[0]
    ncol = 2 + len(images)
    fig, axes = plt.subplots(1, ncol, figsize=(5 * ncol, 4), gridspec_kw={"width_ratios": [1.4] + [1] * (ncol - 1)})
    ax = axes[0]
    for i, (c, lab) in enumerate(zip(("tab:blue", "tab:green", "tab:red"), "xyz")):
        ax.plot(t, ee[:, i], color=c, label=f"EE {lab}")
        ax.plot(t, ref[:, i], color=c, ls="--", lw=0.8, alpha=0.7)
    hold = status == 2
    if hold.any():
        ax.fill_between(t, 0, 1, where=hold, transform=ax.get_xaxis_transform(), color="red", alpha=0.12,
                        label="hold")
    ax.set_xlabel("time in episode [s]")
    ax.set_ylabel("position, base frame [m]")
    ax.set_title(f"demo_{episode}: EE (solid) and reference (dashed)")
    ax.legend(fontsize=7, loc="best")
    ax = axes[1]
    sc = ax.scatter(ee[:, 0], ee[:, 1], c=t, s=2, cmap="viridis")
    ax.plot(ee[0, 0], ee[0, 1], "ko", ms=4, label="start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("EE path from above (colour: time)")
    fig.colorbar(sc, ax=ax, label="s")
    ax.legend(fontsize=7)
    for ax, (cam, img, ti) in zip(axes[2:], images):
        ax.imshow(img)
        ax.set_axis_off()
        ax.set_title(f"camera '{cam}' at {ti:.2f} s")
    if images:
        axes[0].axvline(images[0][2], color="k", lw=0.6, ls=":")
    if task:
        fig.suptitle(f"task: {task}", fontsize=10)
    fig.tight_layout()
    out_png = os.fspath(out_png)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png
