"""Replay of a run: interactive MuJoCo viewer and offscreen video (:mod:`.replay`)."""

from anchorhoi_sim.viewer.replay import VideoInfo, has_display, launch_viewer, render_video

__all__ = ["VideoInfo", "has_display", "launch_viewer", "render_video"]
