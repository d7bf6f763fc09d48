"""Benchmark metrics and tables.

MPJPE: mean over frames and the 22 SMPL-X bodies of |(p - p_pelvis) - (g - g_pelvis)| (mm,
root-aligned); PA-MPJPE after a per-frame similarity Procrustes fit. Object errors: mean position
(mm) and rotation (deg) error. Penetration: max human-object depth over all frames (mm, exact
``mj_geomDistance`` capsule/hull). Contact: fraction of ground-truth engaged frames whose contact
pairs are all within 10 mm. Label F1 over frames x contact groups (positive class) and macro F1 (mean of the engaged- and
released-class F1).
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray


def body_positions(model: mujoco.MjModel, qpos: NDArray[np.float64], bodies: list[int]
                   ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """World positions ``(T, B, 3)`` of ``bodies`` and the object position ``(T, 3)`` / quaternion ``(T, 4)``."""
    d = mujoco.MjData(model)
    obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")
    P, O, Q = [], [], []
    for q in qpos:
        d.qpos[:] = q
        mujoco.mj_kinematics(model, d)
        P.append(d.xpos[bodies].copy())
        O.append(d.xpos[obj].copy())
        Q.append(d.xquat[obj].copy())
    return np.array(P), np.array(O), np.array(Q)


def procrustes(X: NDArray[np.float64], Y: NDArray[np.float64]) -> NDArray[np.float64]:
    """``X`` ``(N, 3)`` aligned to ``Y`` by the best similarity transform."""
    mx, my = X.mean(0), Y.mean(0)
    A, B = X - mx, Y - my
    U, S, Vt = np.linalg.svd(A.T @ B)
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt))
    R = U @ D @ Vt
    s = (S * np.diag(D)).sum() / max((A ** 2).sum(), 1e-12)
    return s * A @ R + my


def pose_errors(P: NDArray[np.float64], G: NDArray[np.float64]) -> tuple[float, float]:
    """Root-aligned MPJPE and PA-MPJPE (mm) of ``(T, B, 3)`` predictions vs ground truth."""
    mp = np.linalg.norm((P - P[:, :1]) - (G - G[:, :1]), axis=2).mean()
    pa = np.mean([np.linalg.norm(procrustes(p, g) - g, axis=1).mean() for p, g in zip(P, G)])
    return 1000 * float(mp), 1000 * float(pa)


def rotation_error_deg(qa: NDArray[np.float64], qb: NDArray[np.float64]) -> NDArray[np.float64]:
    dot = np.abs((qa * qb).sum(axis=1)) / (np.linalg.norm(qa, axis=1) * np.linalg.norm(qb, axis=1))
    return np.degrees(2 * np.arccos(np.clip(dot, -1, 1)))


def f1(pred: NDArray[np.uint8], truth: NDArray[np.uint8]) -> float:
    tp = float(((pred == 1) & (truth == 1)).sum())
    fp = float(((pred == 1) & (truth == 0)).sum())
    fn = float(((pred == 0) & (truth == 1)).sum())
    return 1.0 if tp + fp + fn == 0 else 2 * tp / max(2 * tp + fp + fn, 1e-12)


def macro_f1(pred: NDArray[np.uint8], truth: NDArray[np.uint8]) -> float:
    """Mean of the engaged-class and the released-class F1 (the trivial "always engaged" scores 0.5
    at best when a release exists)."""
    p, t = np.asarray(pred).astype(np.uint8), np.asarray(truth).astype(np.uint8)
    return 0.5 * (f1(p, t) + f1(1 - p, 1 - t))


def format_table(rows: list[dict], columns: list[tuple[str, str, str]]) -> str:
    """A plain-text table; ``columns`` = ``[(key, header, format)]``."""
    head = [h for _, h, _ in columns]
    body = [[(fmt.format(r[k]) if isinstance(r.get(k), (int, float, np.floating)) else str(r.get(k, "-")))
             for k, _, fmt in columns] for r in rows]
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    line = lambda cells: "  ".join(c.rjust(w) for c, w in zip(cells, widths))
    return "\n".join([line(head), line(["-" * w for w in widths]), *(line(b) for b in body)])


TRACK_COLUMNS = [("scenario", "scenario", "{}"), ("frames", "T", "{:d}"), ("mpjpe", "MPJPE mm", "{:.1f}"),
                 ("pa_mpjpe", "PA-MPJPE mm", "{:.1f}"), ("obj_pos", "obj pos mm", "{:.1f}"),
                 ("obj_rot", "obj rot deg", "{:.2f}"), ("pen", "max pen mm", "{:.2f}"),
                 ("contact_ok", "contact<=10mm %", "{:.1f}"), ("label_f1", "label F1", "{:.3f}"),
                 ("label_macro_f1", "macro F1", "{:.3f}"),
                 ("solve_seconds", "solve s", "{:.2f}"), ("seconds", "wall s", "{:.2f}"),
                 ("seconds_min", "best s", "{:.2f}"), ("fps", "frames/s", "{:.1f}")]
BASELINE_COLUMNS = [("scenario", "scenario", "{}"), ("frames", "T", "{:d}"), ("method", "method", "{}"),
                    ("cost", "final cost", "{:.1f}"), ("seconds", "wall s", "{:.2f}"),
                    ("speedup", "LM speed-up", "{:.1f}x"), ("loss_ratio", "loss / LM loss", "{:.3f}"),
                    ("mpjpe", "MPJPE mm", "{:.1f}"), ("obj_pos", "obj pos mm", "{:.1f}")]
