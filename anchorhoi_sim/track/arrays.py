"""Named arrays laid out in one buffer: a fresh ``bytearray`` in one process, or the shared memory
both halves of a split sequence work on (:mod:`~anchorhoi_sim.track.partition`,
:mod:`~anchorhoi_sim.track.worker`)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def array_layout(specs: dict[str, tuple[tuple[int, ...], str]]) -> tuple[dict[str, int], int]:
    """Byte offsets of the ``specs`` arrays in one buffer (64-byte aligned) and its size."""
    offsets, size = {}, 0
    for name, (shape, dtype) in specs.items():
        offsets[name] = size
        size += -(-int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize // 64) * 64
    return offsets, max(size, 64)


class ArrayBundle:
    """Named arrays laid out in one buffer (a fresh ``bytearray``, or shared memory) by
    :func:`array_layout`."""

    def __init__(self, specs: dict[str, tuple[tuple[int, ...], str]], buffer=None) -> None:
        self.specs = specs
        self.offsets, self.nbytes = array_layout(specs)
        self.buffer = bytearray(self.nbytes) if buffer is None else buffer
        self.arrays = {name: np.ndarray(shape, dtype, self.buffer, self.offsets[name])
                       for name, (shape, dtype) in specs.items()}

    def __getitem__(self, name: str) -> NDArray:
        return self.arrays[name]
