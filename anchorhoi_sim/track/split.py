"""When a sequence is solved in two halves (:mod:`~anchorhoi_sim.track.partition`): a constant of its
own, so that the command can start the worker process before the solver's modules load."""

from __future__ import annotations

#: Fewest frames the solver splits in two halves (from about this length a second process pays for
#: its messages: ``examples/split_speed.py``); shorter ones are solved whole.
MIN_SPLIT_FRAMES = 32


def splits(frames: int, static_frame: int = 0) -> bool:
    """Whether tracking ``frames`` frames from the static HOI at ``static_frame`` splits a solve: the
    forward part (frames ``static_frame..frames-1``) or the backward one (``static_frame..0``) is
    long enough."""
    return max(frames - static_frame, static_frame + 1) >= MIN_SPLIT_FRAMES
