"""Write a numpy array as a ``.pt`` file that ``torch.load`` returns as a ``torch.Tensor``, without torch.

The file is torch's own zip serialisation (``torch.save`` since torch 1.6): an uncompressed zip
archive ``NAME/`` holding ``data.pkl``, ``data/0`` (the tensor's bytes, little-endian, 64-byte
aligned as torch aligns them), ``version`` (``3``) and ``byteorder``. ``data.pkl`` is the pickle
``torch.save`` writes for one CPU tensor::

    torch._utils._rebuild_tensor_v2(persistent_id(("storage", torch.<T>Storage, "0", "cpu", numel)),
                                    0, shape, strides, False, collections.OrderedDict())

Only the globals torch's ``weights_only`` loader allows are referenced, so the file loads under
``torch.load(path)`` with either default of ``weights_only`` (torch 1.6 to 2.x).
"""

from __future__ import annotations

import io
import pickle
import zipfile
from pathlib import Path

import numpy as np

#: numpy dtype -> torch's typed storage class name
_STORAGE = {np.dtype(np.float32): "FloatStorage", np.dtype(np.float64): "DoubleStorage",
            np.dtype(np.int64): "LongStorage", np.dtype(np.int32): "IntStorage", np.dtype(np.uint8): "ByteStorage",
            np.dtype(np.bool_): "BoolStorage"}
_ALIGN = 64


class _Pickler(pickle._Pickler):  # the pure-Python pickler lets us write a global without importing it
    def global_(self, module: str, name: str) -> None:
        self.write(pickle.GLOBAL + f"{module}\n{name}\n".encode("ascii"))


def tensor_pickle(array: np.ndarray) -> bytes:
    """``data.pkl`` of one tensor with ``array``'s shape and dtype (its bytes are record ``data/0``)."""
    a = np.asarray(array)
    if a.dtype not in _STORAGE:
        raise TypeError(f"no torch storage for dtype {a.dtype}")
    buf = io.BytesIO()
    p = _Pickler(buf, protocol=2)
    p.write(pickle.PROTO + bytes([2]))
    p.global_("torch._utils", "_rebuild_tensor_v2")
    p.write(pickle.MARK)
    p.write(pickle.MARK)                                   # the storage's persistent id
    p.save("storage")
    p.global_("torch", _STORAGE[a.dtype])
    p.save("0")
    p.save("cpu")
    p.save(int(a.size))
    p.write(pickle.TUPLE + pickle.BINPERSID)
    p.save(0)                                              # storage offset
    p.save(tuple(int(n) for n in a.shape))
    strides = [1] * a.ndim
    for k in range(a.ndim - 2, -1, -1):
        strides[k] = strides[k + 1] * int(a.shape[k + 1])
    p.save(tuple(strides))
    p.save(False)                                          # requires_grad
    p.global_("collections", "OrderedDict")
    p.write(pickle.EMPTY_TUPLE + pickle.REDUCE)            # backward hooks
    p.write(pickle.TUPLE + pickle.REDUCE + pickle.STOP)
    return buf.getvalue()


def _aligned(zf: zipfile.ZipFile, fh, name: str, data: bytes) -> None:
    """Add an uncompressed record whose data starts on a multiple of :data:`_ALIGN` (an extra field
    pads the local header, as torch's writer does)."""
    info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
    info.compress_type = zipfile.ZIP_STORED
    start = fh.tell() + 30 + len(name.encode("utf-8")) + 4      # local header + name + extra's header
    pad = (-start) % _ALIGN
    info.extra = b"FB" + pad.to_bytes(2, "little") + b"Z" * pad
    zf.writestr(info, data)


def write_tensor_pt(path: str | Path, array: np.ndarray) -> None:
    """Write ``array`` (C order) to ``path`` as ``torch.save(torch.from_numpy(array), path)`` would."""
    a = np.ascontiguousarray(array)
    stem = Path(path).stem or "archive"
    raw = a.astype(a.dtype.newbyteorder("<"), copy=False).tobytes()
    with open(path, "wb") as fh, zipfile.ZipFile(fh, "w", zipfile.ZIP_STORED) as zf:
        _aligned(zf, fh, f"{stem}/data.pkl", tensor_pickle(a))
        _aligned(zf, fh, f"{stem}/byteorder", b"little")
        _aligned(zf, fh, f"{stem}/data/0", raw)
        _aligned(zf, fh, f"{stem}/version", b"3\n")
