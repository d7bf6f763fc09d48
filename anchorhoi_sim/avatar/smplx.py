"""Read a user's SMPL-X model file (numpy only) and turn it into a :class:`RiggedAvatar`.

Users bring their own licensed SMPL-X model; none ships with the package. Both official layouts load
without torch, the ``smplx`` package or ``chumpy``:

- ``.npz`` (``SMPLX_NEUTRAL.npz`` as distributed), read with ``allow_pickle=False``;
- ``.pkl`` (a pickled ``dict``, Python-2 era, ``encoding="latin1"``), read with a restricted unpickler:
  ``chumpy`` arrays become a tiny numpy-backed shim (their value is ``.x``), ``scipy.sparse`` matrices
  (``J_regressor``) are rebuilt from their stored ``data``/``indices``/``indptr``, and any other class
  becomes an inert placeholder, so loading a file never runs code from it.

Keys used (everything else in the file is ignored): ``v_template`` (V, 3), ``shapedirs`` (V, 3, S),
``posedirs`` (V, 3, P) or (P, V*3), ``J_regressor`` (J, V) dense or sparse, ``weights`` (V, J),
``kintree_table`` (2, J) (row 0 = parents; the root's entry is -1 or a huge number such as 2**32-1),
``f`` (F, 3); optionally ``gender``.

Shape space: official SMPL-X v1.1 files have S = 400 = 300 shape + 100 expression components; the
v1.0 files have S = 20 = 10 shape + 10 expression (the ``smplx`` package reads them the same way).
Any other S is taken to be all shape components. ``betas`` use the first ``len(betas)`` of them.

Frames: :class:`SMPLXModel` and :func:`shaped_rest` stay in the file's Y-up frame (x = subject's left,
y = up, z = forward). :func:`smplx_avatar` converts to the Z-up world (see its docstring for the exact
relation to SMPL-X ``transl`` and ``global_orient``).
"""

from __future__ import annotations

import importlib
import os
import pickle
import zipfile
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..conventions import yup_to_zup
from ..errors import MAX_NPZ_UNCOMPRESSED, InputError, check_input_file
from .rig import RiggedAvatar
from .skeleton import NUM_BODY_JOINTS, SMPLX_JOINT_NAMES, SMPLX_PARENTS

__all__ = [
    "SMPLXModel",
    "load_smplx_model",
    "shaped_rest",
    "smplx_avatar",
    "pose_corrective_offsets",
    "num_shape_components",
    "body_ancestor",
]

#: Keys every SMPL-X model file must hold.
REQUIRED_KEYS: tuple[str, ...] = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights",
                                  "kintree_table", "f")
NUM_SMPLX_JOINTS = len(SMPLX_JOINT_NAMES)  # 55
_WEIGHT_SUM_TOL = 1e-3


# --------------------------------------------------------------------------------------------------
# The model
# --------------------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class SMPLXModel:
    """The raw SMPL-X arrays, float64, in the file's Y-up frame (metres). Arrays are read-only.

    Attributes:
        v_template: ``(V, 3)`` template (mean-shape) vertices.
        shapedirs: ``(V, 3, S)`` shape (and, for S = 400 / 20, expression) blend shapes.
        posedirs: ``(V, 3, P)`` pose-corrective blend shapes, ``P = 9 * (J - 1)`` (486); a file's
            ``(P, V*3)`` layout is reshaped to this one.
        J_regressor: ``(J, V)`` dense joint regressor.
        weights: ``(V, J)`` skinning weights (rows sum to 1 within 1e-3).
        parents: ``(J,)`` parent index per joint, -1 for the root (``kintree_table[0]``).
        faces: ``(F, 3)`` int64 triangle vertex indices.
        path: the model file, as given.
        gender: ``"neutral"``/``"male"``/``"female"`` if the file has a ``gender`` entry, else None.
    """

    v_template: NDArray[np.float64]
    shapedirs: NDArray[np.float64]
    posedirs: NDArray[np.float64]
    J_regressor: NDArray[np.float64]
    weights: NDArray[np.float64]
    parents: NDArray[np.int_]
    faces: NDArray[np.int_]
    path: str
    gender: str | None = None

    @property
    def num_vertices(self) -> int:
        return int(self.v_template.shape[0])

    @property
    def num_joints(self) -> int:
        return int(self.parents.shape[0])

    @property
    def num_shape_components(self) -> int:
        """How many leading ``shapedirs`` components are body shape (not expression)."""
        return num_shape_components(self.shapedirs.shape[2])


def num_shape_components(S: int) -> int:
    """Body-shape components among ``S`` shapedirs columns: 300 of 400 (v1.1), 10 of 20 (v1.0), else S."""
    if S >= 400:
        return 300
    if S == 20:
        return 10
    return int(S)


# --------------------------------------------------------------------------------------------------
# Restricted unpickling (no chumpy, no code execution)
# --------------------------------------------------------------------------------------------------

class _Inert:
    """Stands in for any class or function a pickle names that we do not allow; does nothing."""

    _qualname = "?"

    def __new__(cls, *args: Any, **kwargs: Any) -> "_Inert":
        return object.__new__(cls)

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        pass

    def __setstate__(self, state: Any) -> None:
        object.__setattr__(self, "_state", state)

    def __call__(self, *args: Any, **kwargs: Any) -> "_Inert":
        return self


class _ChumpyShim(_Inert):
    """A chumpy object: a plain ``chumpy.Ch`` keeps its value in ``x``; ``.r`` / ``__array__`` give it."""

    @property
    def r(self) -> NDArray[Any]:
        state = getattr(self, "_state", None)
        if not isinstance(state, dict):
            raise ValueError(f"chumpy object {self._qualname} carries no state")
        if type(self).__name__ == "Ch" and "x" in state:
            return _to_numpy(state["x"])
        raise ValueError(f"chumpy expression {self._qualname} cannot be evaluated without chumpy; "
                         "convert the file to .npz")

    def __array__(self, dtype: Any = None, copy: Any = None) -> NDArray[Any]:
        r = self.r
        return r if dtype is None else r.astype(dtype)


class _SparseShim(_Inert):
    """A pickled scipy.sparse matrix; rebuilt from its state (works across scipy versions)."""

    def toarray(self) -> NDArray[np.float64]:
        import scipy.sparse as sp

        state = getattr(self, "_state", None)
        if isinstance(state, tuple) and len(state) == 2 and isinstance(state[1], dict):
            state = state[1]
        if not isinstance(state, dict):
            raise ValueError(f"sparse matrix {self._qualname} carries no state")
        shape = state.get("_shape", state.get("shape"))
        if shape is None:
            raise ValueError(f"sparse matrix {self._qualname} has no shape")
        shape = tuple(int(s) for s in shape)
        kind = type(self).__name__[:3]
        data = _to_numpy(state["data"])
        if kind in ("csc", "csr"):
            cls = sp.csc_matrix if kind == "csc" else sp.csr_matrix
            m = cls((data, _to_numpy(state["indices"]), _to_numpy(state["indptr"])), shape=shape)
        elif kind == "coo":
            if "coords" in state:
                row, col = (_to_numpy(c) for c in state["coords"])
            else:
                row, col = _to_numpy(state["row"]), _to_numpy(state["col"])
            m = sp.coo_matrix((data, (row, col)), shape=shape)
        else:
            raise ValueError(f"unsupported sparse format {self._qualname}")
        return np.asarray(m.toarray())


_PY2_MODULES = {"copy_reg": "copyreg", "__builtin__": "builtins"}
_ALLOWED: dict[str, frozenset[str]] = {
    "numpy": frozenset({"ndarray", "dtype"}),
    "numpy.core.multiarray": frozenset({"_reconstruct", "scalar"}),
    "numpy._core.multiarray": frozenset({"_reconstruct", "scalar"}),
    "numpy.core.numeric": frozenset({"_frombuffer"}),
    "numpy._core.numeric": frozenset({"_frombuffer"}),
    "copyreg": frozenset({"_reconstructor", "__newobj__", "__newobj_ex__"}),
    "builtins": frozenset({"object", "set", "frozenset", "list", "dict", "tuple", "slice", "complex",
                           "bytearray", "bytes", "int", "float", "str", "bool"}),
    "_codecs": frozenset({"encode"}),
    "collections": frozenset({"OrderedDict"}),
}
_SHIM_CACHE: dict[tuple[str, str], type] = {}
#: Largest allocation (bytes) a pickle may ask for by size alone (``bytearray(N)``, ``_reconstruct`` of
#: a huge empty array): a model's arrays arrive as data, so a 55-byte file cannot take gigabytes.
MAX_PICKLE_ALLOCATION = 1 << 30


def _sized(fn: Any, module: str, name: str) -> Any:
    """``fn`` guarded against allocations requested by size: ``bytes(N)`` / ``bytearray(N)`` and
    ``_reconstruct(cls, shape, dtype)`` over :data:`MAX_PICKLE_ALLOCATION` raise ``UnpicklingError``."""
    if module == "builtins" and name in ("bytes", "bytearray"):
        def sized_bytes(*args: Any, **kwargs: Any) -> Any:
            if args and isinstance(args[0], int) and not isinstance(args[0], bool):
                if args[0] > MAX_PICKLE_ALLOCATION or args[0] < 0:
                    raise pickle.UnpicklingError(f"{name}({args[0]}) asks for too much memory")
            return fn(*args, **kwargs)
        return sized_bytes
    if name == "_reconstruct":
        def reconstruct(cls: Any, shape: Any, dtype: Any, *rest: Any) -> Any:
            try:
                n = int(np.prod(np.asarray(shape, dtype=np.float64)))
            except (TypeError, ValueError, OverflowError):
                raise pickle.UnpicklingError("array shape is not a tuple of sizes") from None
            if n > MAX_PICKLE_ALLOCATION:
                raise pickle.UnpicklingError(f"array of {n} elements asks for too much memory")
            return fn(cls, shape, dtype, *rest)
        return reconstruct
    return fn


def _shim(base: type, module: str, name: str) -> type:
    key = (module, name)
    if key not in _SHIM_CACHE:
        _SHIM_CACHE[key] = type(name, (base,), {"_qualname": f"{module}.{name}"})
    return _SHIM_CACHE[key]


class _RestrictedUnpickler(pickle.Unpickler):
    """Resolves only numpy/array plumbing; chumpy and scipy.sparse become shims, all else inert."""

    def find_class(self, module: str, name: str) -> Any:
        module = _PY2_MODULES.get(module, module)
        if module == "chumpy" or module.startswith("chumpy."):
            return _shim(_ChumpyShim, module, name)
        if module.startswith("scipy.sparse"):
            return _shim(_SparseShim, module, name)
        if name in _ALLOWED.get(module, ()):
            if module.startswith("numpy.core") and hasattr(np, "_core"):
                module = "numpy._core" + module[len("numpy.core"):]  # numpy 2: no deprecation warning
            return _sized(getattr(importlib.import_module(module), name), module, name)
        return _shim(_Inert, module, name)


def _to_numpy(value: Any) -> NDArray[Any]:
    """An ndarray from an ndarray, scipy.sparse matrix, chumpy shim or anything with ``.r``/``__array__``."""
    if isinstance(value, np.ndarray):
        return value
    if isinstance(value, (_SparseShim, _ChumpyShim)):
        return np.asarray(value.toarray() if isinstance(value, _SparseShim) else value.r)
    if isinstance(value, _Inert):
        raise ValueError(f"holds an unsupported pickled object ({value._qualname})")
    try:
        import scipy.sparse as sp

        if sp.issparse(value):
            return np.asarray(value.toarray())
    except ImportError:  # pragma: no cover - scipy is a dependency
        pass
    if hasattr(value, "r") and not isinstance(value, (list, tuple)):
        return np.asarray(value.r)
    return np.asarray(value)


# --------------------------------------------------------------------------------------------------
# Loading and validation
# --------------------------------------------------------------------------------------------------

def _read_raw(path: Path, src: str) -> dict[str, Any]:
    """The needed raw entries of an ``.npz`` or ``.pkl`` model file (values not yet validated)."""
    if not path.exists():
        raise InputError(src, "no such SMPL-X model file")
    if path.is_dir():
        raise InputError(src, "is a directory; pass the model file itself, e.g. SMPLX_NEUTRAL.npz")
    check_input_file(path, "SMPL-X model")
    try:
        with open(path, "rb") as fh:
            head = fh.read(4)
    except OSError as err:
        raise InputError(src, f"cannot read: {err.strerror or err}") from err
    if not head:
        raise InputError(src, "empty file; expected an SMPL-X model (.npz or .pkl)")

    if head.startswith(b"PK"):
        return _read_npz(path, src)
    if path.suffix.lower() in (".pkl", ".pickle") or head[:1] == b"\x80":
        return _read_pkl(path, src)
    raise InputError(src, "not an SMPL-X model file: expected an .npz archive or a .pkl pickle "
                          "(e.g. SMPLX_NEUTRAL.npz from smpl-x.is.tue.mpg.de)")


def _missing_key_problem(key: str, present: set[str]) -> str:
    needed = ", ".join(REQUIRED_KEYS)
    if sum(k in present for k in REQUIRED_KEYS) <= 1:
        shown = ", ".join(sorted(present)[:8]) + (", ..." if len(present) > 8 else "")
        return (f"missing key '{key}': not an SMPL-X model file (it holds {shown or 'nothing'}; "
                f"a model holds {needed})")
    return f"missing key '{key}' (an SMPL-X model holds {needed})"


def _read_npz(path: Path, src: str) -> dict[str, Any]:
    try:
        with zipfile.ZipFile(path) as zf:
            total = sum(i.file_size for i in zf.infolist())
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as err:
        raise InputError(src, f"cannot read as .npz (truncated or corrupt?): {err}") from None
    if total > MAX_NPZ_UNCOMPRESSED:
        raise InputError(src, f"its arrays would take {total >> 20} MB uncompressed, more than an SMPL-X model has")
    with open(path, "rb") as fh:  # our handle, so it is closed even when numpy gives up half-way
        try:
            archive = np.load(fh, allow_pickle=False)
        except (zipfile.BadZipFile, EOFError, OSError, ValueError) as err:
            raise InputError(src, f"cannot read as .npz (truncated or corrupt?): {err}") from None
        if not isinstance(archive, np.lib.npyio.NpzFile):
            raise InputError(src, "is a single .npy array, not an SMPL-X .npz model archive")
        with archive:
            return _npz_entries(archive, src)


def _npz_entries(archive: Any, src: str) -> dict[str, Any]:
    raw: dict[str, Any] = {}
    names = set(archive.files)
    for key in REQUIRED_KEYS:
        if key not in names:
            raise InputError(src, _missing_key_problem(key, names))
        try:
            raw[key] = archive[key]
        except ValueError as err:
            if "allow_pickle" in str(err):
                raise InputError(src, f"'{key}' is stored as a pickled object array, "
                                      "which is not loaded for safety") from None
            raise InputError(src, f"cannot read '{key}' (truncated or corrupt?): {err}") from None
        except Exception as err:  # zlib.error, BadZipFile (CRC), EOFError, ...
            raise InputError(src, f"cannot read '{key}' (truncated or corrupt?): "
                                  f"{type(err).__name__}: {err}") from None
    if "gender" in names:
        try:
            raw["gender"] = archive["gender"]
        except Exception:
            pass
    return raw


def _read_pkl(path: Path, src: str) -> dict[str, Any]:
    try:
        with open(path, "rb") as fh:
            data = _RestrictedUnpickler(fh, encoding="latin1").load()
    except Exception as err:  # UnpicklingError, EOFError (truncated), ValueError, TypeError, ...
        raise InputError(src, f"cannot unpickle (truncated or not an SMPL-X .pkl?): "
                              f"{type(err).__name__}: {err}") from err
    if not isinstance(data, dict):
        raise InputError(src, f"the pickle holds a {type(data).__name__}, not an SMPL-X model dict")
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise InputError(src, _missing_key_problem(missing[0], {str(k) for k in data}))
    raw = {k: data[k] for k in REQUIRED_KEYS}
    if "gender" in data:
        raw["gender"] = data["gender"]
    return raw


def _array(raw: dict[str, Any], key: str, src: str, *, integer: bool = False) -> NDArray[Any]:
    """``raw[key]`` as a finite float64 (or int64) ndarray, or an InputError naming the key."""
    try:
        a = _to_numpy(raw[key])
    except Exception as err:
        raise InputError(src, f"'{key}' cannot be read as an array: {err}") from err
    if a.dtype.kind not in "biuf":
        raise InputError(src, f"'{key}' is not numeric (dtype {a.dtype})")
    if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        bad = int(np.count_nonzero(~np.isfinite(a)))
        raise InputError(src, f"'{key}' contains {bad} NaN/Inf value{'s' if bad != 1 else ''}")
    if integer:
        if a.dtype.kind == "f":
            if not np.array_equal(a, np.round(a)):
                raise InputError(src, f"'{key}' must hold integers")
        return np.asarray(a).astype(np.int64) if a.dtype.kind != "u" else a.astype(np.uint64)
    return np.ascontiguousarray(a, dtype=np.float64)


def _shape_error(src: str, key: str, got: tuple[int, ...], want: str) -> InputError:
    return InputError(src, f"'{key}' has shape {got}, expected {want}")


def _decode_gender(value: Any) -> str | None:
    try:
        if isinstance(value, np.ndarray):
            value = value.item() if value.size == 1 else None
        if isinstance(value, bytes):
            value = value.decode("latin1")
        if isinstance(value, str) and value.strip():
            return value.strip().lower()
    except Exception:
        pass
    return None


def load_smplx_model(path: str | PathLike[str]) -> SMPLXModel:
    """Load and validate an SMPL-X model file (``.npz`` or ``.pkl``).

    Raises :class:`InputError` ``(path, problem)`` for a missing file, a file that is not a model, a
    truncated or corrupt archive, a missing key, a wrong shape or a NaN/Inf entry.
    """
    src = os.fspath(path)
    raw = _read_raw(Path(src), src)

    v_template = _array(raw, "v_template", src)
    if v_template.ndim != 2 or v_template.shape[1] != 3 or v_template.shape[0] < 4:
        raise _shape_error(src, "v_template", v_template.shape, "(V, 3) with V >= 4")
    V = v_template.shape[0]

    kintree = _array(raw, "kintree_table", src, integer=True)
    if kintree.ndim != 2 or kintree.shape[0] != 2 or kintree.shape[1] < 1:
        raise _shape_error(src, "kintree_table", kintree.shape, "(2, J)")
    J = kintree.shape[1]
    if J != NUM_SMPLX_JOINTS:
        hint = {24: " (an SMPL file?)", 52: " (an SMPL-H file?)", 16: " (a MANO file?)"}.get(J, "")
        raise InputError(src, f"'kintree_table' has {J} joints; an SMPL-X model has "
                              f"{NUM_SMPLX_JOINTS}{hint}")
    raw_parents = kintree[0].astype(np.float64)  # huge uint32 roots survive as floats for the check
    parents = np.empty(J, dtype=np.int64)
    parents[0] = -1
    if not (raw_parents[0] < 0 or raw_parents[0] >= J):
        raise InputError(src, f"'kintree_table' root entry is {int(raw_parents[0])}, expected -1 or a "
                              "huge number")
    for j in range(1, J):
        p = raw_parents[j]
        if not 0 <= p < j:
            raise InputError(src, f"'kintree_table' gives joint {j} the parent {int(p)}; parents must "
                                  "precede their children")
        parents[j] = int(p)
    if tuple(int(p) for p in parents) != SMPLX_PARENTS:
        bad = next(j for j in range(J) if int(parents[j]) != SMPLX_PARENTS[j])
        raise InputError(src, f"'kintree_table' differs from the SMPL-X tree at joint {bad} "
                              f"({SMPLX_JOINT_NAMES[bad]}): parent {int(parents[bad])}, expected "
                              f"{SMPLX_PARENTS[bad]}")

    shapedirs = _array(raw, "shapedirs", src)
    if shapedirs.ndim == 2 and shapedirs.shape == (V, 3):
        shapedirs = shapedirs[:, :, None]
    if shapedirs.ndim != 3 or shapedirs.shape[:2] != (V, 3) or shapedirs.shape[2] < 1:
        raise _shape_error(src, "shapedirs", shapedirs.shape, f"(V, 3, S) = ({V}, 3, S)")

    P = 9 * (J - 1)
    posedirs = _array(raw, "posedirs", src)
    if posedirs.shape == (V, 3, P):
        pass
    elif posedirs.shape == (P, V * 3):  # the smplx package's in-memory layout
        posedirs = np.ascontiguousarray(posedirs.T.reshape(V, 3, P))
    elif posedirs.shape == (V * 3, P):
        posedirs = np.ascontiguousarray(posedirs.reshape(V, 3, P))
    else:
        raise _shape_error(src, "posedirs", posedirs.shape, f"(V, 3, P) = ({V}, 3, {P}) or "
                                                            f"(P, V*3) = ({P}, {3 * V})")

    J_regressor = _array(raw, "J_regressor", src)
    if J_regressor.shape != (J, V):
        raise _shape_error(src, "J_regressor", J_regressor.shape, f"(J, V) = ({J}, {V})")

    weights = _array(raw, "weights", src)
    if weights.shape != (V, J):
        raise _shape_error(src, "weights", weights.shape, f"(V, J) = ({V}, {J})")
    sums = weights.sum(axis=1)
    worst = int(np.argmax(np.abs(sums - 1.0)))
    if abs(sums[worst] - 1.0) > _WEIGHT_SUM_TOL:
        raise InputError(src, f"'weights' row {worst} sums to {sums[worst]:.6g}, expected 1")
    if weights.min() < -_WEIGHT_SUM_TOL:
        raise InputError(src, f"'weights' has a negative entry ({weights.min():.3g})")

    faces = _array(raw, "f", src, integer=True)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.shape[0] < 1:
        raise _shape_error(src, "f", faces.shape, "(F, 3)")
    if faces.min() < 0 or faces.max() >= V:
        raise InputError(src, f"'f' indexes vertices {int(faces.min())}..{int(faces.max())}, but there "
                              f"are only {V}")
    faces = faces.astype(np.int64)

    arrays = (v_template, shapedirs, posedirs, J_regressor, weights, parents, faces)
    for a in arrays:
        a.setflags(write=False)
    return SMPLXModel(v_template=v_template, shapedirs=shapedirs, posedirs=posedirs,
                      J_regressor=J_regressor, weights=weights, parents=parents, faces=faces,
                      path=src, gender=_decode_gender(raw.get("gender")))


# --------------------------------------------------------------------------------------------------
# Shape, pose correctives, avatar
# --------------------------------------------------------------------------------------------------

def _as_model(path_or_model: SMPLXModel | str | PathLike[str]) -> SMPLXModel:
    return path_or_model if isinstance(path_or_model, SMPLXModel) else load_smplx_model(path_or_model)


def _betas(model: SMPLXModel, betas: ArrayLike | None) -> NDArray[np.float64]:
    """``(n,)`` float64 betas, validated against the model's shape components."""
    if betas is None:
        return np.zeros(0)
    try:
        b = np.asarray(betas, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise InputError("betas", f"must be a list of numbers: {err}") from err
    if b.ndim == 2 and b.shape[0] == 1:  # (1, n) as stored in SMPL-X parameter files
        b = b[0]
    if b.ndim == 0:
        b = b[None]
    if b.ndim != 1:
        raise InputError("betas", f"must be a flat list of numbers, got shape {b.shape}")
    if not np.all(np.isfinite(b)):
        raise InputError("betas", "contains NaN/Inf")
    n_shape = model.num_shape_components
    if len(b) > n_shape:
        raise InputError("betas", f"{len(b)} values given, but {model.path} has only {n_shape} shape "
                                  "components")
    return b


def shaped_rest(model: SMPLXModel, betas: ArrayLike | None = None
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Shaped rest mesh and joints in the file's Y-up frame, metres.

    ``v_shaped = v_template + shapedirs[..., :n] @ betas`` ``(V, 3)`` and ``joints = J_regressor @
    v_shaped`` ``(J, 3)``, with ``n = len(betas)`` (``betas`` ``(n,)``, a list or array; None = mean
    shape). Raises :class:`InputError` if ``n`` exceeds the model's shape components.
    """
    b = _betas(model, betas)
    v_shaped = np.array(model.v_template, dtype=np.float64)
    if len(b):
        v_shaped += model.shapedirs[:, :, : len(b)] @ b
    joints = model.J_regressor @ v_shaped
    return v_shaped, joints


def pose_corrective_offsets(model: SMPLXModel, local_rotations: ArrayLike) -> NDArray[np.float64]:
    """Pose-corrective vertex offsets ``(V, 3)`` (metres, Y-up model frame), added to ``v_shaped``
    before skinning, as in SMPL-X: ``posedirs @ vec(R_j - I for j = 1..J-1)``.

    ``local_rotations``: ``(J, 3, 3)`` joint rotations relative to the parent, *in the SMPL-X Y-up
    frame* (row-major flattening, as ``smplx.lbs``); ``(22, 3, 3)`` is accepted and the remaining
    joints (jaw, eyes, fingers) are taken at rest. Rotations ``Rz`` of the Z-up world skeleton convert
    as ``R_YUP_FROM_ZUP @ Rz @ R_ZUP_FROM_YUP``; offsets convert to Z-up with ``yup_to_zup``.
    The rest pose (all identities) gives zeros.
    """
    R = np.asarray(local_rotations, dtype=np.float64)
    J = model.num_joints
    if R.ndim != 3 or R.shape[1:] != (3, 3) or R.shape[0] not in (J, NUM_BODY_JOINTS):
        raise ValueError(f"local_rotations must be ({J}, 3, 3) or ({NUM_BODY_JOINTS}, 3, 3), "
                         f"got {R.shape}")
    if R.shape[0] < J:
        R = np.concatenate([R, np.broadcast_to(np.eye(3), (J - R.shape[0], 3, 3))], axis=0)
    feature = (R[1:] - np.eye(3)).reshape(-1)  # (9 * (J - 1),)
    V, _, P = model.posedirs.shape
    return (model.posedirs.reshape(V * 3, P) @ feature).reshape(V, 3)


def body_ancestor(parents: Sequence[int] | NDArray[np.int_], j: int,
                  num_body: int = NUM_BODY_JOINTS) -> int:
    """The nearest ancestor of joint ``j`` (or ``j`` itself) among the first ``num_body`` joints."""
    while j >= num_body:
        j = int(parents[j])
    return j


def _gender_from_name(path: str) -> str | None:
    stem = Path(path).stem.upper()
    for g in ("FEMALE", "MALE", "NEUTRAL"):  # FEMALE first: it contains MALE
        if g in stem:
            return g.lower()
    return None


def smplx_avatar(path_or_model: SMPLXModel | str | PathLike[str], betas: ArrayLike | None = None, *,
                 body_only: bool = True) -> RiggedAvatar:
    """A :class:`RiggedAvatar` of an SMPL-X body at the T-pose rest, in the Z-up world.

    Args:
        path_or_model: an SMPL-X model file (``.npz``/``.pkl``) or a loaded :class:`SMPLXModel`.
        betas: ``(n,)`` shape coefficients (list or array, ``n`` <= shape components); None = mean.
        body_only: keep the 22 body joints and fold the skinning weights of joints 22+ into their
            nearest body ancestor (jaw, eyes -> ``head``; fingers -> the wrist), so rows still sum
            to 1; False keeps all 55 joints.

    Frame: ``p_world = yup_to_zup(p_smplx) + rest_offset`` for every vertex and joint, where
    ``p_smplx`` is the shaped rest (:func:`shaped_rest`, no ``transl``) and ``rest_offset`` ``(3,)``
    (metres, Z-up) puts the lowest vertex at z = 0 and the pelvis at x = y = 0.

    Recovering SMPL-X parameters: SMPL-X rotates the body about its rest pelvis ``J0`` (Y-up,
    ``shaped_rest(model, betas)[1][0]``) and then adds ``transl``, so its posed pelvis is
    ``J0 + transl`` whatever the pose. For a world pelvis (root body) position ``p_root`` and world
    rotation ``R_root`` (rest frames world-aligned):

        transl        = zup_to_yup(p_root - rest_offset) - J0
                      = zup_to_yup(p_root - avatar.joints[0])     # avatar.joints[0] = pelvis at rest
        global_orient = R_YUP_FROM_ZUP @ R_root @ R_ZUP_FROM_YUP  (as axis-angle)

    and likewise each body joint's local rotation ``R_YUP_FROM_ZUP @ R_local @ R_ZUP_FROM_YUP``.
    With the avatar standing at rest (``p_root = avatar.joints[0]``), ``transl = 0``.

    ``source`` records ``model`` (path), ``betas``, ``num_shape_components``, ``body_only``,
    ``height_m`` and ``gender`` (from the file's ``gender`` entry, else from the file name, e.g.
    ``SMPLX_NEUTRAL`` -> ``"neutral"``; absent if neither says; ``gender_from`` tells which).
    """
    model = _as_model(path_or_model)
    b = _betas(model, betas)
    v_shaped, joints_y = shaped_rest(model, b)

    vertices = yup_to_zup(v_shaped)
    joints = yup_to_zup(joints_y)
    rest_offset = np.array([-joints[0, 0], -joints[0, 1], -vertices[:, 2].min()])
    vertices = vertices + rest_offset
    joints = joints + rest_offset

    weights = np.clip(np.asarray(model.weights, dtype=np.float64), 0.0, None)
    parents = np.asarray(model.parents, dtype=np.int64)
    names: tuple[str, ...] = SMPLX_JOINT_NAMES
    if body_only:
        folded = weights[:, :NUM_BODY_JOINTS].copy()
        for j in range(NUM_BODY_JOINTS, model.num_joints):
            folded[:, body_ancestor(parents, j)] += weights[:, j]
        weights = folded
        joints = joints[:NUM_BODY_JOINTS]
        parents = parents[:NUM_BODY_JOINTS].copy()
        names = SMPLX_JOINT_NAMES[:NUM_BODY_JOINTS]
    weights = weights / weights.sum(axis=1, keepdims=True)

    source: dict[str, Any] = {
        "model": model.path,
        "betas": [float(x) for x in b],
        "num_shape_components": model.num_shape_components,
        "body_only": bool(body_only),
        "height_m": float(vertices[:, 2].max() - vertices[:, 2].min()),
    }
    if model.gender is not None:
        source["gender"], source["gender_from"] = model.gender, "file"
    elif (g := _gender_from_name(model.path)) is not None:
        source["gender"], source["gender_from"] = g, "filename"

    return RiggedAvatar(
        name="smplx",
        joint_names=tuple(names),
        parents=parents,
        joints=np.ascontiguousarray(joints),
        vertices=np.ascontiguousarray(vertices),
        faces=np.array(model.faces, dtype=np.int64),
        weights=np.ascontiguousarray(weights),
        rest_offset=rest_offset,
        source=source,
    )
