"""Run the benchmark: scenario -> rendered OpenPose files -> ``track`` -> metrics; baselines on the
same objective; the real capture when present."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from anchorhoi_sim.bench.report import body_positions, f1, macro_f1, pose_errors, rotation_error_deg
from anchorhoi_sim.bench.workdir import work_directory
from anchorhoi_sim.model.bodyfit import DEFAULT_COLLISION
from anchorhoi_sim.track.residuals import evaluate


def score(problem, model, qpos, gt_qpos, labels=None, gt_labels=None) -> dict:
    """Metrics of ``qpos`` vs ``gt_qpos`` (see :mod:`anchorhoi_sim.bench.report`)."""
    bodies = list(problem.layout.human_bodies)
    P, O, Q = body_positions(model, qpos, bodies)
    G, Og, Qg = body_positions(model, gt_qpos, bodies)
    mp, pa = pose_errors(P, G)
    ev = evaluate(problem, qpos, jac=False)
    out = {"mpjpe": mp, "pa_mpjpe": pa, "obj_pos": 1000 * float(np.linalg.norm(O - Og, axis=1).mean()),
           "obj_rot": float(rotation_error_deg(Q, Qg).mean()), "pen": 1000 * float(ev.pen_depth.max())}
    if gt_labels is not None and len(problem.contacts):
        col = {g: i for i, g in enumerate(problem.contact_groups)}
        eng = np.stack([gt_labels[:, col[c.body]] for c in problem.contacts], axis=1).astype(bool)
        ok = (ev.contact_dist <= 0.010) | ~eng
        frames = eng.any(axis=1)
        out["contact_ok"] = 100.0 * float(ok[frames].all(axis=1).mean()) if frames.any() else 100.0
        out["label_f1"] = f1(labels, gt_labels) if labels is not None else float("nan")
        out["label_macro_f1"] = macro_f1(labels, gt_labels) if labels is not None else float("nan")
    return out


def bench_scenario(name: str, frames: int = 150, *, workdir: str | Path | None = None, baselines: bool = True,
                   adam_iterations: int = 1000, scipy_frames: int = 6, iterations: int = 25,
                   progress: bool = True, cache_dir=None, collision: str = DEFAULT_COLLISION,
                   repeat: int = 3, masks: bool = False, noise_seed: int = 0) -> tuple[dict, list[dict]]:
    """Track scenario ``name`` through real files; returns (metrics row, baseline rows).

    ``masks``: also render the object masks and track with the silhouette term.
    ``noise_seed``: seed of the rendered keypoints' pixel noise, confidences and dropped frames.
    ``workdir``: where the scenario's files and run go (kept); default a temporary directory, removed.

    The tracking runs ``repeat`` times (identical results: it is deterministic); the row's wall time
    (``run_track``: read the inputs, solve, write the run directory) is the median and ``seconds_min``
    the fastest, since wall clocks on shared machines jitter; ``solve_seconds`` is the median time of
    the solve alone (:func:`~anchorhoi_sim.track.run.track`).
    """
    from anchorhoi_sim.bench.baselines import adam, scipy_least_squares
    from anchorhoi_sim.bench.render import render_keypoints, write_keypoints, write_object_masks
    from anchorhoi_sim.bench.scenarios import make_scenario
    from anchorhoi_sim.keypoints.camera import write_camera
    from anchorhoi_sim.track.run import contact_pairs_to_json, run_track
    from anchorhoi_sim.motion import load_motion
    import json

    with work_directory(workdir, f"bench_{name}_") as tmp:
        sc = make_scenario(name, tmp / "scene", frames=frames, cache_dir=cache_dir, collision=collision)
        np.savez(tmp / "ground_truth.npz", qpos=sc.qpos, labels=sc.labels, groups=np.array(sc.groups))
        seq, rinfo = render_keypoints(sc.model, sc.qpos, sc.camera, seed=noise_seed)
        write_keypoints(seq, tmp / "keypoints")
        write_camera(sc.camera, tmp / "camera.json")
        (tmp / "contacts.json").write_text(json.dumps(contact_pairs_to_json(sc.contacts)))
        if masks:
            write_object_masks(sc.model, sc.qpos, sc.camera, tmp / "masks")
        # one-time warp compilation outside the timing
        from anchorhoi_sim.track.kernels import reproject
        reproject(np.zeros((1, 3)) + [0, 0, 1], np.zeros((1, 2)), np.ones(1),
                  np.array([1.0, 1, 0, 0, 0, 0, 0, 0, 0, 0]), np.eye(3), np.zeros(3), 1.0)
        walls, solves = [], []
        for _ in range(max(1, int(repeat))):
            t0 = time.perf_counter()
            result = run_track(tmp / "scene", tmp / "keypoints", tmp / "camera.json", tmp / "run",
                               contacts=tmp / "contacts.json", iterations=iterations, overwrite=True, progress=progress,
                               object_masks=tmp / "masks" if masks else None)
            walls.append(time.perf_counter() - t0)
            solves.append(result.seconds)
        wall = float(np.median(walls))
        motion = load_motion(tmp / "run" / "motion.npz")
        problem = result.problem                    # the final solve's objective (labels, stance, ...)
        row = {"scenario": name + (" +masks" if masks else ""), "frames": frames, "seconds": wall,
               "seconds_min": min(walls), "fps": frames / wall,
               "solve_seconds": float(np.median(solves)), "occluded": rinfo["occluded_fraction"],
               **{f"t_{k.replace(' ', '_')}": v for k, v in result.stages.items()},
               **score(problem, sc.model, motion.qpos, sc.qpos, result.labels, sc.labels)}
        base_rows = []
        if baselines:
            q0 = result.final_start
            # same objective as LM's final pass (labels fixed), same start as that pass
            from anchorhoi_sim.track.solver import levenberg_marquardt
            lm = levenberg_marquardt(problem, q0, max_iterations=iterations, progress=False)
            lm_cost, lm_time = lm.cost, lm.seconds

            def accuracy(q):                        # where a method's motion ends, against the truth
                sc_q = score(problem, sc.model, q, sc.qpos)
                return {"mpjpe": sc_q["mpjpe"], "obj_pos": sc_q["obj_pos"]}

            base_rows.append({"scenario": name, "frames": frames, "method": "LM (ours)", "cost": lm_cost,
                              "seconds": lm_time, "speedup": 1.0, "loss_ratio": 1.0, **accuracy(lm.qpos)})
            # the tracked motion is that solve's, then the skin clearance pass
            row.update({f"solve_{k}": v for k, v in accuracy(result.passes[-1].qpos).items()})
            # the same objective started at the ground truth: a lower cost there would blame the optimiser
            # (a better minimum it missed), a higher one the objective (it prefers what we found); its
            # accuracy is how far the objective's own minimum near the truth lies from it
            truth = levenberg_marquardt(problem, sc.qpos, max_iterations=iterations, progress=False)
            base_rows.append({"scenario": name, "frames": frames, "method": "LM from ground truth",
                              "cost": truth.cost, "seconds": truth.seconds, "speedup": truth.seconds / lm_time,
                              "loss_ratio": truth.cost / lm_cost, **accuracy(truth.qpos)})
            if adam_iterations:
                q_adam, c, s = adam(problem, q0, iterations=adam_iterations)
                base_rows.append({"scenario": name, "frames": frames, "method": f"Adam-{adam_iterations}", "cost": c,
                                  "seconds": s, "speedup": s / lm_time, "loss_ratio": c / lm_cost,
                                  **accuracy(q_adam)})
            if scipy_frames:
                small = problem.first_frames(scipy_frames)
                qs0 = q0[:scipy_frames]
                lm_s = levenberg_marquardt(small, qs0, max_iterations=iterations, progress=False)
                _, c, s = scipy_least_squares(small, qs0)
                base_rows.append({"scenario": name, "frames": scipy_frames, "method": "LM (ours, reduced)",
                                  "cost": lm_s.cost, "seconds": lm_s.seconds, "speedup": 1.0, "loss_ratio": 1.0})
                base_rows.append({"scenario": name, "frames": scipy_frames, "method": "scipy trf FD (reduced)",
                                  "cost": c, "seconds": s, "speedup": s / lm_s.seconds, "loss_ratio": c / lm_s.cost})
        return row, base_rows
