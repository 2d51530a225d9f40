"""MP4 videos of the MuJoCo scene (``--video FILE.mp4`` of ``replay``, ``replay-episode`` and ``demo``).

Frames are the robot's offscreen renders (:meth:`teledex_rt.robot.MujocoRobot.render`) at ``fps`` of
simulated time, written by imageio-ffmpeg (pip, it ships its own ffmpeg; the extra ``video``) as H.264.
A new file only: an existing one is never overwritten.
"""

from __future__ import annotations

from .errors import ConfigError
from .paths import out_file

FPS = 30.0
SIZE = (640, 480)  #: width, height [px]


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
        out_file("--video", path, what="videos")
        if not path.lower().endswith(".mp4"):
            raise ConfigError("--video", path, "an .mp4 file")
        self.path, self.robot, self.fps, self.size = path, robot, float(fps), size
        self._writer = imageio_ffmpeg.write_frames(path, size, fps=self.fps, codec="libx264", quality=7,
                                                   macro_block_size=16, ffmpeg_log_level="error")
        self._writer.send(None)  # start ffmpeg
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
