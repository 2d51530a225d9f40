"""MP4 videos of the MuJoCo scene (``--video FILE.mp4`` of ``replay``, ``replay-episode`` and ``demo``).

Frames are the robot's offscreen renders (:meth:`teledex_rt.robot.MujocoRobot.render`) at ``fps`` of
simulated time, written by imageio-ffmpeg (pip, it ships its own ffmpeg; the extra ``video``) as H.264.
A new file only: an existing one is never overwritten (refused by :func:`video_path` where the command
reads its arguments, before any heavy work; the file is then created exclusively, so a race is refused too).
"""

from __future__ import annotations

import contextlib
import os

from .errors import ConfigError
from .paths import out_file

FPS = 30.0
SIZE = (640, 480)  #: width, height [px]


def video_path(path: str, field: str = "--video") -> str:
    """``--video``'s path, checked where it enters: a new ``.mp4`` file in an existing folder.

    Raises:
        ConfigError: naming ``field``, the path and what is allowed.
    """
    out_file(field, path, what="videos")
    if not path.lower().endswith(".mp4"):
        raise ConfigError(field, path, "an .mp4 file")
    return path


class SceneVideo:
    """Call :meth:`tick` with each control tick's time [s]; a frame is rendered every 1 / fps of it.

    Raises:
        ConfigError: the file exists, its folder does not, or imageio-ffmpeg is missing.
    """

    def __init__(self, path: str, robot, fps: float = FPS, size: tuple[int, int] = SIZE):
        try:
            import imageio_ffmpeg
        except ImportError:
            raise ConfigError("--video", path, "a video needs imageio-ffmpeg: pip install 'teledex-rt[video]'") from None
        video_path(path)
        try:  # created here, exclusively (ffmpeg itself would overwrite): a file made since the check is refused
            open(path, "xb").close()
        except FileExistsError:
            raise ConfigError("--video", path, "a file that does not exist yet (videos are never "
                                               "overwritten)") from None
        except OSError as exc:
            raise ConfigError("--video", path, f"a file that can be created ({exc.strerror})") from None
        self.path, self.robot, self.fps, self.size = path, robot, float(fps), size
        try:  # ffmpeg writes over the empty file made above (our own)
            self._writer = imageio_ffmpeg.write_frames(path, size, fps=self.fps, codec="libx264", quality=7,
                                                       macro_block_size=16, ffmpeg_log_level="error")
            self._writer.send(None)  # start ffmpeg
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(path)
            raise
        self._next = None
        self.frames = 0

    def tick(self, t: float) -> None:
        if self._next is not None and t < self._next:
            return
        self._next = t + 1.0 / self.fps if self._next is None else self._next + 1.0 / self.fps
        self._writer.send(self.robot.render(width=self.size[0], height=self.size[1]))
        self.frames += 1

    def close(self) -> None:
        self._writer.close()
