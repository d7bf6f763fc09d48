"""Pickles that load unchanged in other Python stacks (numpy 1.x or 2.x, with torch), and a safe reader.

A numpy array pickled by numpy 2 names ``numpy._core.multiarray._reconstruct``, which numpy < 1.26 (the
numpy of IsaacGym-era trainers such as PHC) cannot import. :func:`dumps` writes every array as the call
``numpy.array(nested_list, dtype_string)`` instead, and an array wrapped in :class:`TorchTensor` as
``torch.from_numpy(numpy.array(...))``: the file then unpickles to a real ``torch.Tensor`` of the
array's dtype wherever torch is installed, while writing it needs neither torch nor a particular numpy.

:func:`loads` reads such a file without torch (tensors come back as numpy arrays) and refuses any
other global, so reading an untrusted file cannot run code.
"""

from __future__ import annotations

import io
import pickle
from dataclasses import dataclass

import numpy as np

#: The globals a portable pickle may reference, and what the safe reader maps them to.
_NUMPY_ARRAY = ("numpy", "array")
_TORCH_FROM_NUMPY = ("torch", "from_numpy")


@dataclass(frozen=True)
class TorchTensor:
    """Marks an array to be stored as a ``torch.Tensor`` (same dtype) for readers that have torch."""

    array: np.ndarray


class _Pickler(pickle._Pickler):  # the pure-Python pickler lets us write a global without importing it
    def _global(self, module: str, name: str) -> None:
        self.write(pickle.GLOBAL + f"{module}\n{name}\n".encode("ascii"))

    def _array(self, a: np.ndarray) -> None:
        if a.dtype.kind not in "biuf":
            raise TypeError(f"portable pickle holds numeric arrays only, not {a.dtype}")
        self._global(*_NUMPY_ARRAY)
        self.save((a.tolist(), a.dtype.str))
        self.write(pickle.REDUCE)

    def save(self, obj, save_persistent_id=True):  # noqa: D102 (pickle API)
        if isinstance(obj, TorchTensor):
            self._global(*_TORCH_FROM_NUMPY)
            self.write(pickle.MARK)
            self._array(np.ascontiguousarray(obj.array))
            self.write(pickle.TUPLE + pickle.REDUCE)
            return
        if isinstance(obj, np.ndarray):
            self._array(obj)
            return
        if isinstance(obj, np.generic):
            obj = obj.item()
        super().save(obj, save_persistent_id)


def dumps(obj: object) -> bytes:
    """Pickle ``obj`` (dicts, lists, str, numbers, numpy arrays, :class:`TorchTensor`), protocol 4."""
    buf = io.BytesIO()
    _Pickler(buf, protocol=4).dump(obj)
    return buf.getvalue()


class _SafeUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if (module, name) == _NUMPY_ARRAY:
            return np.array
        if (module, name) == _TORCH_FROM_NUMPY:
            return np.asarray
        raise pickle.UnpicklingError(f"refuses the global {module}.{name}")


def loads(data: bytes) -> object:
    """Read what :func:`dumps` wrote, without torch; any other global raises ``UnpicklingError``."""
    return _SafeUnpickler(io.BytesIO(data)).load()


def globals_referenced(data: bytes) -> set[tuple[str, str]]:
    """The ``(module, name)`` globals a pickle references (for tests and audits)."""
    import pickletools

    out = set()
    for op, arg, _ in pickletools.genops(data):
        if op.name == "GLOBAL":
            module, name = str(arg).split(" ", 1)
            out.add((module, name))
        elif op.name == "STACK_GLOBAL":
            out.add(("<stack>", "<stack>"))
    return out
