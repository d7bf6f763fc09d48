"""The term interface: what a residual term of the tracking objective declares and computes.

A term is an immutable object built from the problem's settings and schedule
(:func:`~anchorhoi_sim.track.terms.build_terms`). One evaluation runs one kinematics sweep over the
frames for all terms together (:func:`~anchorhoi_sim.track.residuals.evaluate`):

1. pass 1: ``mj_kinematics`` of every frame, keeping what the terms' :class:`Needs` ask for
   (:class:`~anchorhoi_sim.track.residuals.FramePoses`); each term's :meth:`Term.begin` then works on
   all frames at once and returns its per-evaluation state;
2. pass 2: per frame, ``mj_kinematics`` (and ``mj_comPos`` with Jacobians: ``mj_jac*`` read what it
   fills), then :meth:`Term.frame` of each term in order: that frame's row blocks ``(r, J, cost)``;
3. :meth:`Term.finish`: rows formed over all frames at once (:class:`FrameBatch`,
   :class:`DiagonalRows`) or, for a term whose rows couple ``couples`` = 2 or 3 consecutive frames,
   the per-frame quantities (:class:`Quantities`) those rows are formed from.

A coupling term forms its rows from the quantities of the whole sequence (:meth:`CouplingTerm.coupled`
for the cost, :meth:`CouplingTerm.normal_rows` for the normal equations), so the sequence can be
swept in two halves (:mod:`~anchorhoi_sim.track.partition`) and the rows across the cut formed once.

Rows are square roots of the cost: ``cost = 1/2 |r|^2``. ``robust`` names the model: ``"squared"``
(plain least squares), ``"gmof"`` (Geman-McClure square root) or ``"gmof-reweighted"`` (the cost is
the Geman-McClure one; the normal equations take its reweighted model, same gradient,
:func:`~anchorhoi_sim.track.robust.gmof_reweighted`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar

import mujoco
import numpy as np
from numpy.typing import NDArray

#: One block of rows of one frame: residuals ``(m,)``, Jacobian ``(m, nv)`` (``None`` without
#: Jacobians) and its cost ``1/2 |r|^2``.
Block = tuple[NDArray[np.float64], "NDArray[np.float64] | None", float]


def block(r: NDArray[np.float64], J: NDArray[np.float64] | None) -> Block:
    """A :data:`Block` with its cost ``1/2 r . r``."""
    return r, J, 0.5 * float(r @ r)


@dataclass(frozen=True)
class Needs:
    """What a term reads from pass 1 of the sweep (every frame's poses)."""

    bodies: bool = False         # xpos, xmat (T, nbody, 3 | 9)
    sites: bool = False          # site_xpos (T, nsite, 3)
    geoms: bool = False          # geom_xpos, geom_xmat (T, ngeom, 3 | 9)
    per_frame: bool = True       # pass 2 (the frame's MuJoCo state: Jacobians, distance queries)


@dataclass
class Sweep:
    """One evaluation's inputs as terms see them: ``qpos`` ``(T, nq)``, whether Jacobians are
    wanted, the poses of pass 1 and the ``MjData`` that holds frame ``t`` during pass 2."""

    model: mujoco.MjModel
    data: mujoco.MjData
    qpos: NDArray[np.float64]
    jac: bool
    poses: Any                                  # residuals.FramePoses

    @property
    def T(self) -> int:
        return len(self.qpos)

    @property
    def nv(self) -> int:
        return int(self.model.nv)


@dataclass
class FrameBatch:
    """Rows with the same count on every frame: ``r`` ``(T, m)``, ``J`` ``(T, m, nv)`` (or ``None``)."""

    r: NDArray[np.float64]
    J: NDArray[np.float64] | None
    cost: float = 0.0


@dataclass
class DiagonalRows:
    """One row per dof and frame, ``r`` ``(T, nv)`` = ``sqrt_w * diff(target_t, q_t)``: Jacobian
    ``sqrt_w`` on linear dofs (``linear``) and ``sqrt_w[dofs] * D_t`` on each free-joint rotation,
    ``rot[t]`` = ``[(dofs, _, D_t (3, 3))]`` (empty list: no rotation rows)."""

    r: NDArray[np.float64]
    sqrt_w: NDArray[np.float64]
    linear: NDArray[np.int_]
    rot: list
    cost: float = 0.0

    def add_to(self, D: NDArray[np.float64], g: NDArray[np.float64]) -> None:
        """Add ``J^T J`` into the diagonal blocks ``D`` ``(T, nv, nv)`` and ``J^T r`` into ``g``."""
        sw, lin = self.sqrt_w, self.linear
        D[:, lin, lin] += sw[lin] ** 2
        g[:, lin] += sw[lin] * self.r[:, lin]
        if self.rot:
            for k, (dofs, _, _) in enumerate(self.rot[0]):
                Jb = sw[dofs][None, :, None] * np.array([rot[k][2] for rot in self.rot])   # (T, 3, 3)
                D[:, dofs[:, None], dofs[None, :]] += np.matmul(Jb.transpose(0, 2, 1), Jb)
                g[:, dofs] += np.einsum("tki,tk->ti", Jb, self.r[:, dofs])

    def frame_jacobian(self, t: int) -> NDArray[np.float64]:
        """``(nv, nv)`` Jacobian of frame ``t``'s rows."""
        sw = self.sqrt_w
        B = np.diag(sw)
        if self.rot:
            for dofs, _, Db in self.rot[t]:
                B[np.ix_(dofs, dofs)] = sw[dofs][:, None] * Db
        return B


@dataclass
class Quantities:
    """Per-frame quantities a coupling term forms its rows from: ``values`` (name -> ``(T, ...)``,
    what the cost needs) and ``jacobians`` (name -> ``(T, ..., nv)``; ``None`` without Jacobians)."""

    values: dict[str, NDArray[np.float64]] = field(default_factory=dict)
    jacobians: dict[str, NDArray[np.float64]] | None = None


@dataclass
class IntervalRows:
    """Rows coupling frames t and t+1 only, one block per interval: ``t`` ``(n,)`` unique, ``r``
    ``(n, k)``, ``Ja`` / ``Jb`` ``(n, k, nv)`` their Jacobians w.r.t. ``dq_t`` / ``dq_{t+1}``."""

    t: NDArray[np.int_]
    r: NDArray[np.float64]
    Ja: NDArray[np.float64] | None
    Jb: NDArray[np.float64] | None

    def residual(self) -> NDArray[np.float64]:
        return self.r.ravel()

    def add_to(self, D: NDArray[np.float64], B1: NDArray[np.float64], B2: NDArray[np.float64],
               g: NDArray[np.float64]) -> None:
        """Add ``J^T J`` into ``D`` and ``B1`` (= H[t, t+1]) and ``J^T r`` into ``g`` in place."""
        if not len(self.t):
            return
        nv = D.shape[-1]
        t, Ja, Jb = self.t, self.Ja, self.Jb
        # only the dofs that move the rows' points have nonzero columns
        cols = np.flatnonzero(np.abs(Ja).sum(axis=(0, 1)) + np.abs(Jb).sum(axis=(0, 1)))
        Ja, Jb = Ja[:, :, cols], Jb[:, :, cols]
        JaT, JbT = Ja.transpose(0, 2, 1), Jb.transpose(0, 2, 1)
        # flat indices of the (cols x cols) sub-blocks of blocks t; t is unique
        idx = t[:, None] * (nv * nv) + (cols[:, None] * nv + cols[None, :]).ravel()[None, :]
        n = len(t)
        D.reshape(-1)[idx] += np.matmul(JaT, Ja).reshape(n, -1)
        D.reshape(-1)[idx + nv * nv] += np.matmul(JbT, Jb).reshape(n, -1)
        B1.reshape(-1)[idx] += np.matmul(JaT, Jb).reshape(n, -1)
        g += self.gradient(len(g), nv)

    def gradient(self, T: int, nv: int) -> NDArray[np.float64]:
        """``J^T r`` ``(T, nv)``."""
        g = np.zeros((T, nv))
        if len(self.t):
            g[self.t] += np.einsum("nkv,nk->nv", self.Ja, self.r)
            g[self.t + 1] += np.einsum("nkv,nk->nv", self.Jb, self.r)
        return g

    def jacobian(self, T: int, nv: int) -> NDArray[np.float64]:
        """The dense ``(n k, T nv)`` Jacobian (small problems only)."""
        k = self.r.shape[1] if self.r.ndim == 2 else 0
        J = np.zeros((len(self.t), k, T * nv))
        for i, ti in enumerate(self.t):
            J[i, :, ti * nv:(ti + 1) * nv] = self.Ja[i]
            J[i, :, (ti + 1) * nv:(ti + 2) * nv] = self.Jb[i]
        return J.reshape(-1, T * nv)


class Term:
    """A residual term (module docstring). Subclasses set the class attributes and override
    :meth:`begin` / :meth:`frame` / :meth:`finish` as they need.

    ``name``: its id; ``costs``: the cost entries it reports (default ``(name,)``); ``couples``: how
    many consecutive frames one row couples; ``needs``: what it reads from pass 1; ``robust``: its
    robust model.
    """

    name: ClassVar[str] = ""
    costs: ClassVar[tuple[str, ...]] = ()
    couples: ClassVar[int] = 1
    needs: ClassVar[Needs] = Needs()
    robust: ClassVar[str] = "squared"

    @property
    def cost_names(self) -> tuple[str, ...]:
        return self.costs or (self.name,)

    def begin(self, sweep: Sweep) -> Any:
        """Per-evaluation state from pass 1 (all frames at once); default ``None``."""
        return None

    def frame(self, state: Any, sweep: Sweep, t: int) -> list[Block]:
        """Frame ``t``'s row blocks (``sweep.data`` holds frame t); default none."""
        return []

    def finish(self, state: Any, sweep: Sweep) -> "FrameBatch | DiagonalRows | Quantities | None":
        """What the term forms over all frames after pass 2; default nothing."""
        return None

    def measures(self, state: Any) -> dict[str, NDArray[np.float64]]:
        """Unweighted per-frame measurements the term takes on the way (e.g. contact distances),
        reported with the evaluation; default none."""
        return {}


class CouplingTerm(Term, ABC):
    """A term whose rows couple ``couples`` consecutive frames, formed from :class:`Quantities` of
    the whole sequence."""

    couples: ClassVar[int] = 2

    def jacobian_shapes(self, T: int, nv: int) -> dict[str, tuple[int, ...]]:
        """Shapes of the :attr:`Quantities.jacobians` of a ``T``-frame sequence."""
        return {}

    @abstractmethod
    def coupled(self, qpos: NDArray[np.float64], values: dict[str, NDArray[np.float64]], jac: bool
                ) -> tuple[dict[str, float], Any]:
        """The costs of the rows at ``qpos`` from the whole sequence's ``values``, and what
        :meth:`normal_rows` / :meth:`exact_rows` need besides the Jacobians (kept by the caller)."""

    @abstractmethod
    def normal_rows(self, pending: Any, jacobians: dict[str, NDArray[np.float64]]):
        """The rows the normal equations take (``add_to(D, B1, B2, g)``)."""

    @abstractmethod
    def exact_rows(self, pending: Any, jacobians: dict[str, NDArray[np.float64]] | None):
        """The cost's own rows and their exact Jacobian (``residual()``, ``jacobian(T, nv)``,
        ``gradient(T, nv)``)."""
