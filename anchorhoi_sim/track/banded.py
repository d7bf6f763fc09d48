"""Symmetric positive definite block-pentadiagonal systems ``H x = b`` (the tracker's normal equations).

``H`` has ``T`` diagonal blocks ``D_t`` of size ``n``, ``B1_t = H[t, t+1]`` and ``B2_t = H[t, t+2]``
(frames couple with their two neighbours on either side). :class:`BlockCholesky` factors it in
``O(T n^3)`` block by block.

:class:`SplitCholesky` solves the same system as two independent halves and a small separator
(nested dissection with one separator): frames ``s`` and ``s + 1`` decouple ``[0, s)`` from
``[s + 2, T)`` (no block couples frames three apart). The left half is eliminated from frame 0 up, the
right half from frame ``T - 1`` down, so each half's coupling to the separator is its last two
blocks; each leaves a partial Schur complement on the separator (:meth:`BlockCholesky.factor` with
``tail=2``), their sum is factored densely (``2n``), and each half then back-substitutes on its own.
The two halves (:class:`Half`) share nothing but the input blocks and a few ``n``-sized blocks, so
they can run in two processes (:mod:`~anchorhoi_sim.track.partition`); the arithmetic does not depend
on where they run.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import blas, lapack

from anchorhoi_sim.track.split import MIN_SPLIT_FRAMES  # noqa: F401  (re-exported: the split's threshold)


@dataclass
class NormalEquations:
    """``H = J^T J`` as blocks and the gradient ``g = J^T r``.

    Attributes: D ``(T, nv, nv)`` diagonal blocks; B1 ``(T-1, nv, nv)`` = H[t, t+1];
    B2 ``(T-2, nv, nv)`` = H[t, t+2]; g ``(T, nv)``.
    """

    D: NDArray[np.float64]
    B1: NDArray[np.float64]
    B2: NDArray[np.float64]
    g: NDArray[np.float64]

    def matvec(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """``H @ x`` for ``x`` ``(T, nv)`` (batched matrix-vector products)."""
        y = _blocks_times(self.D, x)
        y[:-1] += _blocks_times(self.B1, x[1:])
        y[1:] += _blocks_times(self.B1, x[:-1], transpose=True)
        if len(self.B2):
            y[:-2] += _blocks_times(self.B2, x[2:])
            y[2:] += _blocks_times(self.B2, x[:-2], transpose=True)
        return y


def _blocks_times(A: NDArray[np.float64], x: NDArray[np.float64], transpose: bool = False) -> NDArray[np.float64]:
    """``A[t] @ x[t]`` (or ``A[t].T @ x[t]``) ``(k, n)`` for blocks ``A`` ``(k, n, n)`` and ``x`` ``(k, n)``."""
    if transpose:
        return np.matmul(x[:, None, :], A)[:, 0]
    return np.matmul(A, x[:, :, None])[:, :, 0]


class NotPositiveDefinite(ArithmeticError):
    pass


class BlockCholesky:
    """Solver of symmetric block-pentadiagonal systems ``H x = b`` of one shape (``T`` blocks of ``n``).

    Block Cholesky ``H = L L^T`` with ``L[t, t] = C_t`` (lower), ``L[t, t-1]``, ``L[t, t-2]``, in
    BLAS-3 steps per block: two triangular solves (``dtrsm``), one symmetric rank-``2n`` update of
    the pivot by ``[L[t, t-2], L[t, t-1]]`` (``dsyrk``), one ``dgemm`` and one ``dpotrf`` (about
    ``6 n^3`` flops; no explicit inverses). The pivots ``D_t`` + damping and the off-diagonal blocks
    ``H[t, t-1]``, ``H[t, t-2]`` (frozen rows and columns cleared) are copied into the factor buffers
    in one vectorised pass over all blocks first, so the per-block loop only calls BLAS and LAPACK.
    The buffers are allocated once (Fortran-order views of ``(T, n, n)`` and ``(T, 2, n, n)``
    arrays), so repeated solves (one per damping trial) allocate nothing per block. The inputs
    ``D``, ``B1``, ``B2`` are never written (one factorisation per damping trial).

    With ``tail=2`` the last two blocks ``a = T-2``, ``b = T-1`` are left partial (they are a
    separator that other blocks couple to as well): their pivots hold ``D - L L^T`` over the blocks
    eliminated so far, without ``dpotrf``, and ``L[b, a]`` holds ``H[b, a] - L[b, b-2] L[a, b-2]^T``
    (see :meth:`tail_blocks`).
    """

    def __init__(self, T: int, n: int) -> None:
        self.shape = (T, n)
        # _S[t] holds C_t^T (C-order), _L[t] holds L[t, t-2]^T, L[t, t-1]^T: Fortran-order block views
        self._S = np.empty((T, n, n))
        self._L = np.empty((T, 2, n, n))
        self._C = list(self._S.transpose(0, 2, 1))                      # lower Cholesky factors of the pivots
        self._L21 = list(self._L.reshape(T, 2 * n, n).transpose(0, 2, 1))   # (n, 2n): [L[t, t-2], L[t, t-1]]
        self._L2 = [b[:, :n] for b in self._L21]                        # L[t, t-2]
        self._L1 = [b[:, n:] for b in self._L21]                        # L[t, t-1]

    def solve(self, D: NDArray[np.float64], B1: NDArray[np.float64], B2: NDArray[np.float64],
              b: NDArray[np.float64], damping: NDArray[np.float64] | None = None,
              frozen: NDArray[np.bool_] | None = None) -> NDArray[np.float64]:
        """``x`` ``(T, n)`` for the blocks ``D`` ``(T, n, n)``, ``B1`` = H[t, t+1], ``B2`` = H[t, t+2]
        and ``b`` ``(T, n)``; ``damping`` ``(T, n)`` is added to the diagonal of ``D``; on ``frozen``
        ``(T, n)`` dofs the rows and columns of H count as 0 with a unit pivot (``D``, ``B1`` and ``B2``
        are not modified). Raises :class:`NotPositiveDefinite` if a pivot block is not positive definite."""
        self.load(D, B1, B2, damping, frozen)
        self.factor()
        return self.backward(self.forward(b)[0])

    def load(self, D: NDArray[np.float64], B1: NDArray[np.float64], B2: NDArray[np.float64],
             damping: NDArray[np.float64] | None, frozen: NDArray[np.bool_] | None) -> None:
        """All blocks at once into the buffers: pivots ``D_t`` + damping, ``H[t, t-1]`` and ``H[t, t-2]``,
        with the rows and columns of ``frozen`` ``(T, n)`` dofs cleared and a unit pivot."""
        if D.shape[:2] != self.shape:
            raise ValueError(f"system of shape {D.shape[:2]}, solver built for {self.shape}")
        S, L = self._S, self._L                 # transposed blocks: S[t] = C_t^T, L[t, k] = L[t, t-2+k]^T
        S[...] = D                              # = D^T: H is symmetric (only one triangle is read)
        L[1:, 1] = B1                           # H[t, t-1]^T = H[t-1, t]
        L[2:, 0] = B2
        if frozen is not None:
            t, i = np.nonzero(frozen)
            S[t, i, :] = 0.0
            S[t, :, i] = 0.0
            S[t, i, i] = 1.0
            L[t, :, :, i] = 0.0                 # rows of H[t, t-1], H[t, t-2]
            for k, off in ((1, 1), (0, 2)):     # columns of H[t+1, t], H[t+2, t]
                sel = t + off < len(L)
                L[t[sel] + off, k, i[sel], :] = 0.0
        if damping is not None:
            T, n = self.shape
            S.reshape(T, n * n)[:, ::n + 1] += damping  # the diagonals

    def clear_tail(self) -> None:
        """Zero the loaded pivots of the last two blocks and the coupling between them (another
        solver carries them; this one adds only what its other blocks contribute)."""
        T, _ = self.shape
        self._S[T - 2:] = 0.0
        self._L[T - 1, 1] = 0.0

    def factor(self, tail: int = 0) -> None:
        """Block by block, the factor of the loaded blocks in place (see :meth:`load`); with ``tail=2``
        the last two blocks stay partial (class docstring)."""
        T, _ = self.shape
        if tail not in (0, 2) or T < tail + 1:
            raise ValueError(f"tail {tail} for {T} blocks")
        C, L1, L2, L21 = self._C, self._L1, self._L2, self._L21
        dtrsm, dsyrk, dgemm, dpotrf = blas.dtrsm, blas.dsyrk, blas.dgemm, lapack.dpotrf
        for t in range(T):
            S = C[t]
            partial_b = tail and t == T - 1     # L[b, a] would need C_a, which is not final
            if t >= 2:                          # L2 C_{t-2}^T = H[t, t-2]
                dtrsm(1.0, C[t - 2], L2[t], side=1, lower=1, trans_a=1, overwrite_b=1)
                dgemm(-1.0, L2[t], L1[t - 1], beta=1.0, c=L1[t], trans_b=1, overwrite_c=1)
            if t >= 1 and not partial_b:        # L1 C_{t-1}^T = H[t, t-1] - L2 L1[t-1]^T
                dtrsm(1.0, C[t - 1], L1[t], side=1, lower=1, trans_a=1, overwrite_b=1)
                dsyrk(-1.0, L21[t] if t >= 2 else L1[t], beta=1.0, c=S, lower=1, overwrite_c=1)
            elif partial_b and t >= 2:
                dsyrk(-1.0, L2[t], beta=1.0, c=S, lower=1, overwrite_c=1)
            if tail and t >= T - 2:
                continue
            _, info = dpotrf(S, lower=1, clean=0, overwrite_a=1)    # the upper triangle is never read
            if info != 0:
                raise NotPositiveDefinite(f"block {t} is not positive definite")

    def tail_blocks(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """After ``factor(tail=2)``: the partial pivots of blocks ``a``, ``b`` (symmetric, full) and the
        partial ``H[b, a]`` ``(n, n)`` (copies)."""
        T, _ = self.shape
        Pa, Pb = (np.tril(self._C[k]) for k in (T - 2, T - 1))
        return Pa + np.tril(Pa, -1).T, Pb + np.tril(Pb, -1).T, np.array(self._L1[T - 1])

    def forward(self, b: NDArray[np.float64], tail: int = 0) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        """Forward substitution ``y = L^{-1} b`` ``(T, n)`` with the last factor; with ``tail=2`` over the
        first ``T - 2`` blocks only, also returning ``(2, n)`` what they subtract from the tail's
        right-hand sides (``L[a, :a] y``, ``L[b, :a] y``; ``None`` without a tail)."""
        T, n = self.shape
        C, L1, L21 = self._C, self._L1, self._L21
        dtrsv, dgemv = blas.dtrsv, blas.dgemv
        y = np.array(b, dtype=float)            # each row becomes its solution in place
        flat = y.reshape(-1)
        for t in range(T - tail):               # y_t = C_t^{-1} (b_t - L[t, t-2] y_{t-2} - L[t, t-1] y_{t-1})
            r = y[t]
            if t >= 2:
                dgemv(-1.0, L21[t], flat[(t - 2) * n:t * n], beta=1.0, y=r, overwrite_y=1)
            elif t == 1:
                dgemv(-1.0, L1[t], y[0], beta=1.0, y=r, overwrite_y=1)
            dtrsv(C[t], r, lower=1, overwrite_x=1)
        if not tail:
            return y, None
        a = T - 2
        corr = np.zeros((2, n))
        corr[0] = L1[a] @ y[a - 1] + (self._L2[a] @ y[a - 2] if a >= 2 else 0.0)
        corr[1] = self._L2[T - 1] @ y[a - 1]
        return y, corr

    def backward(self, y: NDArray[np.float64], tail_x: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
        """Backward substitution ``x = L^{-T} y`` in place of ``y`` ``(T, n)``; with ``tail_x`` ``(2, n)``
        (the tail's solution) over the first ``T - 2`` blocks only, the tail taken as given."""
        T, _ = self.shape
        C, L1, L2 = self._C, self._L1, self._L2
        dtrsv, dgemv = blas.dtrsv, blas.dgemv
        x = y
        start = T - 1
        if tail_x is not None:
            x[T - 2:] = tail_x
            start = T - 3
        for t in range(start, -1, -1):          # x_t = C_t^{-T} (y_t - L[t+1, t]^T x_{t+1} - L[t+2, t]^T x_{t+2})
            r = x[t]
            if t + 1 < T:
                dgemv(-1.0, L1[t + 1], x[t + 1], beta=1.0, y=r, trans=1, overwrite_y=1)
            if t + 2 < T:
                dgemv(-1.0, L2[t + 2], x[t + 2], beta=1.0, y=r, trans=1, overwrite_y=1)
            dtrsv(C[t], r, lower=1, trans=1, overwrite_x=1)
        return x


def block_cholesky_solve(D: NDArray[np.float64], B1: NDArray[np.float64], B2: NDArray[np.float64],
                         b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Solve the symmetric block-pentadiagonal system ``H x = b`` (``b``, ``x``: ``(T, n)``) once
    (see :class:`BlockCholesky`)."""
    return BlockCholesky(*D.shape[:2]).solve(D, B1, B2, b)




def separator_frame(T: int) -> int:
    """First separator frame ``s`` of a ``T``-frame split (frames ``s``, ``s + 1`` in the middle)."""
    return T // 2 - 1


@dataclass
class Half:
    """One half of a split system (:class:`SplitCholesky`): frames ``[0, s + 2)`` eliminated upward
    (``side="left"``) or ``[s, T)`` eliminated downward (``side="right"``), the separator ``s, s + 1``
    last. The left half carries the separator's own blocks; the right half only its couplings to them.

    Every method takes and returns arrays in frame order (the right half reverses internally).
    """

    T: int
    n: int
    s: int
    side: str
    chol: BlockCholesky = field(init=False, repr=False)
    _y: NDArray[np.float64] | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.side not in ("left", "right"):
            raise ValueError(f"side {self.side!r}")
        self.chol = BlockCholesky(self.s + 2 if self.side == "left" else self.T - self.s, self.n)

    def _local(self, a: NDArray | None) -> NDArray | None:
        """Per-frame array ``a`` ``(T, ...)`` restricted to this half, in elimination order."""
        if a is None:
            return None
        return a[:self.s + 2] if self.side == "left" else a[self.s:][::-1]

    def factor(self, D: NDArray[np.float64], B1: NDArray[np.float64], B2: NDArray[np.float64],
               damping: NDArray[np.float64] | None, frozen: NDArray[np.bool_] | None
               ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Factor this half of the full blocks ``D`` ``(T, n, n)``, ``B1``, ``B2`` (damping and frozen
        dofs as in :meth:`BlockCholesky.load`, ``(T, n)``); returns its part of the separator's Schur
        complement: ``(S[s, s], S[s+1, s+1], S[s+1, s])``."""
        s, ch = self.s, self.chol
        if self.side == "left":
            ch.load(D[:s + 2], B1[:s + 1], B2[:s], self._local(damping), self._local(frozen))
        else:
            dmp = None if damping is None else self._local(damping).copy()
            if dmp is not None:
                dmp[-2:] = 0.0                  # the separator's own blocks belong to the left half
            ch.load(D[s:][::-1], B1[s:][::-1].transpose(0, 2, 1), B2[s:][::-1].transpose(0, 2, 1),
                    dmp, self._local(frozen))
            ch.clear_tail()                     # D[s], D[s+1] and H[s, s+1] belong to the left half
        ch.factor(tail=2)
        Pa, Pb, Q = ch.tail_blocks()
        if self.side == "left":                 # a = s, b = s + 1
            return Pa, Pb, Q
        return Pb, Pa, Q.T                      # a = s + 1, b = s; Q = partial H[s, s+1]

    def forward(self, b: NDArray[np.float64]) -> NDArray[np.float64]:
        """Forward substitution over this half's interior for ``b`` ``(T, n)``; returns ``(2, n)`` what
        it subtracts from the separator's right-hand sides (frames ``s``, ``s + 1``)."""
        self._y, corr = self.chol.forward(self._local(b), tail=2)
        return corr if self.side == "left" else corr[::-1]

    def backward(self, x_sep: NDArray[np.float64]) -> NDArray[np.float64]:
        """Backward substitution given the separator's solution ``(2, n)`` (frames ``s``, ``s + 1``);
        returns the solution on this half's interior in frame order (``(s, n)`` or ``(T - s - 2, n)``)."""
        if self._y is None:
            raise RuntimeError("backward before forward")
        sep = x_sep if self.side == "left" else x_sep[::-1]
        x = self.chol.backward(self._y, tail_x=np.asarray(sep, float))
        self._y = None
        return x[:self.s].copy() if self.side == "left" else x[:self.T - self.s - 2][::-1].copy()


def separator_solve(parts: list[tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]]
                    ) -> NDArray[np.float64]:
    """Lower Cholesky factor ``(2n, 2n)`` of the separator's Schur complement, the sum of the halves'
    ``(S[s, s], S[s+1, s+1], S[s+1, s])`` parts."""
    S11 = sum(p[0] for p in parts)
    S22 = sum(p[1] for p in parts)
    S21 = sum(p[2] for p in parts)
    n = len(S11)
    M = np.empty((2 * n, 2 * n), order="F")
    M[:n, :n], M[n:, n:], M[n:, :n], M[:n, n:] = S11, S22, S21, S21.T
    c, info = lapack.dpotrf(M, lower=1, clean=1, overwrite_a=1)
    if info != 0:
        raise NotPositiveDefinite("separator block is not positive definite")
    return c


def separator_substitute(factor: NDArray[np.float64], b_sep: NDArray[np.float64],
                         corrections: list[NDArray[np.float64]]) -> NDArray[np.float64]:
    """The separator's solution ``(2, n)`` from its factor, its right-hand sides ``b_sep`` ``(2, n)``
    and the halves' :meth:`Half.forward` corrections."""
    rhs = np.array(b_sep, dtype=float).ravel()
    for c in corrections:
        rhs -= np.asarray(c).ravel()
    y = blas.dtrsv(factor, rhs, lower=1)
    return blas.dtrsv(factor, y, lower=1, trans=1).reshape(2, -1)


class SplitCholesky:
    """Solver of the block-pentadiagonal system of :class:`BlockCholesky` as two halves and a separator
    (module docstring), both halves in this process. Same interface as :meth:`BlockCholesky.solve`."""

    def __init__(self, T: int, n: int) -> None:
        if T < 8:
            raise ValueError(f"{T} frames are too few to split (8 at least)")
        self.shape = (T, n)
        self.s = separator_frame(T)
        self.left, self.right = Half(T, n, self.s, "left"), Half(T, n, self.s, "right")

    def solve(self, D: NDArray[np.float64], B1: NDArray[np.float64], B2: NDArray[np.float64],
              b: NDArray[np.float64], damping: NDArray[np.float64] | None = None,
              frozen: NDArray[np.bool_] | None = None) -> NDArray[np.float64]:
        if D.shape[:2] != self.shape:
            raise ValueError(f"system of shape {D.shape[:2]}, solver built for {self.shape}")
        s = self.s
        factor = separator_solve([h.factor(D, B1, B2, damping, frozen) for h in (self.left, self.right)])
        corr = [h.forward(b) for h in (self.left, self.right)]
        x_sep = separator_substitute(factor, b[s:s + 2], corr)
        return assemble(self.shape, s, self.left.backward(x_sep), x_sep, self.right.backward(x_sep))


def assemble(shape: tuple[int, int], s: int, left: NDArray[np.float64], sep: NDArray[np.float64],
             right: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(T, n)`` solution from the left interior ``(s, n)``, the separator ``(2, n)`` and the right
    interior ``(T - s - 2, n)``."""
    x = np.empty(shape)
    x[:s], x[s:s + 2], x[s + 2:] = left, sep, right
    return x
