"""An mp4 writer every browser plays: H.264 (yuv420p, ``+faststart``) through the ffmpeg binary that
``imageio-ffmpeg`` ships, else OpenCV's MPEG-4 Part 2 (``mp4v``) with a warning, since Chromium and
Firefox refuse mp4v (``DEMUXER_ERROR_NO_SUPPORTED_STREAMS``). H.264 in yuv420p needs even sizes: an
odd width or height is padded by one pixel (black) on the right / bottom.
"""

from __future__ import annotations

import warnings
from fractions import Fraction
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

H264 = "h264"
MP4V = "mp4v"
FALLBACK_NOTE = ("no ffmpeg with libx264 (imageio-ffmpeg is missing: pip install imageio-ffmpeg); writing "
                 "MPEG-4 Part 2 (mp4v), which web browsers do not play")


class VideoCodecWarning(UserWarning):
    """The video could not be written as H.264."""


def _ffmpeg_has_x264() -> str | None:
    """The imageio-ffmpeg binary if it is installed and has libx264, else None."""
    try:
        import imageio_ffmpeg
        exe = imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return None
    import subprocess

    try:
        out = subprocess.run([exe, "-hide_banner", "-encoders"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return exe if " libx264 " in out else None


class Mp4Writer:
    """Write RGB frames ``(height, width, 3)`` uint8 to ``path`` at ``fps``; :attr:`codec` says which codec."""

    def __init__(self, path: str | Path, width: int, height: int, fps: float, codec: str | None = None) -> None:
        self.path, self.size, self.fps = Path(path), (int(width), int(height)), float(fps)
        self.codec = codec or (H264 if _ffmpeg_has_x264() else MP4V)
        if self.codec == H264:
            import imageio_ffmpeg

            rate = Fraction(self.fps).limit_denominator(1001)
            self._gen = imageio_ffmpeg.write_frames(
                str(self.path), self.size, fps=float(rate), codec="libx264", pix_fmt_in="rgb24",
                pix_fmt_out="yuv420p", quality=None, macro_block_size=1, ffmpeg_log_level="error",
                output_params=["-crf", "20", "-preset", "veryfast", "-movflags", "+faststart",
                               "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2"])
            self._gen.send(None)
        else:
            import cv2

            warnings.warn(f"{self.path.name}: {FALLBACK_NOTE}", VideoCodecWarning, stacklevel=2)
            self._cv = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, self.size)
            if not self._cv.isOpened():
                raise OSError(f"cv2.VideoWriter could not open an mp4 ('mp4v') writer for {self.path}")

    def write(self, rgb: NDArray[np.uint8]) -> None:
        if self.codec == H264:
            self._gen.send(np.ascontiguousarray(rgb))
        else:
            self._cv.write(np.ascontiguousarray(rgb[:, :, ::-1]))

    def close(self) -> None:
        if self.codec == H264:
            self._gen.close()
        else:
            self._cv.release()
