"""Where the time of one ``anchorhoi-sim track`` command goes: a stage table and whole-command wall times.

    python examples/startup_bench.py                          # ../shared/real/largetable_000_seed, with masks
    python examples/startup_bench.py --python /work/venv-main/bin/python --work /tmp/w   # another install
    git archive REF | tar -x -C /tmp/base && python examples/startup_bench.py --pythonpath /tmp/base  # a git ref
    python examples/startup_bench.py --reference REF/motion.npz   # also: the motion within 0.1 mm of REF

The case's inputs are prepared once (``compose`` and ``contacts --object-masks``, in ``--work``, reused
when there); then only ``track --object-masks`` is measured, as a user runs it:

* **stages**: one run of the command under a small harness (``python -c HARNESS``) that wraps the
  functions the command calls and attributes each second to the innermost stage (wall and this
  process's CPU): imports (every first import, wherever it happens), Warp initialisation and kernel
  loading, input reading, masks, scene compile, input checks, problem build, the solve (its own
  sub-stages from ``solver_log.json``), writing, and the interpreter's start and exit;
* **whole command**: ``--repeat`` runs of ``python -m anchorhoi_sim track ...``; the median wall time
  (process start included) and CPU time (user + sys, the worker process included).

``--python`` runs the command with another interpreter (e.g. a venv with another checkout installed
editable), ``--pythonpath`` with another source tree first on ``PYTHONPATH`` (e.g. ``git archive``
of the commit before, to measure "before"); the table names the package directory that ran. On a loaded machine wall times are inflated; CPU times and the shares
within one run are the steadier numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DEFAULT_CASE = Path(__file__).resolve().parents[1].parent / "shared" / "real" / "largetable_000_seed"
#: m: the motion may move this far from ``--reference`` (sites, bodies, object) and still count as unchanged.
TOLERANCE = 1e-4

#: Runs in the measured interpreter: ``python -c HARNESS TIMINGS.json ARGV...``. Wraps functions (by
#: module and attribute, applied when that module is first imported) in exclusive stage timers, runs
#: the CLI, and writes the totals at exit (after the package's own exit hooks, e.g. the worker's).
HARNESS = r'''
import atexit, builtins, inspect, json, sys, time
T0_EPOCH, T0, C0 = time.time(), time.perf_counter(), time.process_time()
OUT, ARGV = sys.argv[1], sys.argv[2:]
totals, stack = {}, []

def enter(name):
    stack.append([name, time.perf_counter(), time.process_time(), 0.0, 0.0])

def leave():
    name, w0, c0, cw, cc = stack.pop()
    w, c = time.perf_counter() - w0, time.process_time() - c0
    t = totals.setdefault(name, [0.0, 0.0])
    t[0] += w - cw
    t[1] += c - cc
    if stack:
        stack[-1][3] += w
        stack[-1][4] += c

def timed(fn, name):
    def wrapper(*a, **k):
        enter(name)
        try:
            return fn(*a, **k)
        finally:
            leave()
    wrapper.__wrapped__ = fn
    return wrapper

PATCHES = {   # module -> [(dotted attribute, stage)]
    "warp": [("init", "warp init")],
    "warp._src.context": [("Module.load", "warp kernel load")],
    "mujoco": [("MjModel.from_xml_path", "scene compile")],
    "anchorhoi_sim.keypoints.camera": [("read_camera", "read inputs")],
    "anchorhoi_sim.keypoints.openpose": [("read_openpose_dir", "read inputs"), ("require_keypoints", "read inputs")],
    "anchorhoi_sim.contacts": [("read_contacts", "read inputs")],
    "anchorhoi_sim.track.settings": [("load_settings", "read inputs"), ("parse_weights", "read inputs")],
    "anchorhoi_sim.track.silhouette": [("read_object_masks", "masks")],
    "anchorhoi_sim.keypoints.detector_sites": [("adapt_to_detector", "input checks")],
    "anchorhoi_sim.track.worker": [("start", "worker start")],
    "anchorhoi_sim.motion": [("motion_from_qpos", "write"), ("save_motion", "write")],
    "anchorhoi_sim.track.run": [("load_settings", "read inputs"), ("parse_weights", "read inputs"),
                                ("read_object_masks", "masks"), ("tracker_pairs", "input checks"),
                                ("cap_pairs", "input checks"), ("build_problem", "problem build"),
                                ("track", "solve"), ("bundle_files", "write"),
                                ("run_track", "other (paths, staging, copies)")],
}
patched = set()

def apply_patches():
    for mod, items in PATCHES.items():
        m = sys.modules.get(mod)
        if m is None or mod in patched or getattr(m, "__spec__", None) is None:
            continue
        patched.add(mod)
        for dotted, stage in items:
            *path, attr = dotted.split(".")
            owner = m
            for p in path:
                owner = getattr(owner, p)
            fn = getattr(owner, attr, None)
            if fn is None:
                continue
            w = timed(fn, stage)
            raw = vars(owner).get(attr) if isinstance(owner, type) else None
            setattr(owner, attr, staticmethod(w) if raw is not None and not inspect.isfunction(raw) else w)
            for other in list(sys.modules.values()):      # names already bound by `from mod import attr`
                if other is not m and getattr(other, "__name__", "").startswith("anchorhoi_sim") and not path \
                        and getattr(other, attr, None) is fn:
                    setattr(other, attr, w)

real_import = builtins.__import__

def timed_import(name, globals=None, locals=None, fromlist=(), level=0):
    if level == 0 and name in sys.modules:
        return real_import(name, globals, locals, fromlist, level)
    enter("imports")
    try:
        return real_import(name, globals, locals, fromlist, level)
    finally:
        leave()
        if not stack:
            apply_patches()
        elif stack[-1][0] != "imports":
            apply_patches()

builtins.__import__ = timed_import

def finish():
    while stack:
        leave()
    totals.setdefault("exit (exit hooks, worker shutdown)", [0.0, 0.0])
    with open(OUT, "w") as f:
        json.dump({"t0_epoch": T0_EPOCH, "wall": time.perf_counter() - T0, "cpu": time.process_time() - C0,
                   "stages": totals, "code": CODE, "package": PACKAGE}, f)

CODE = PACKAGE = None
atexit.register(finish)          # registered first: runs after every later exit hook
enter("cli (argparse, dispatch)")
import anchorhoi_sim.cli as cli
PACKAGE = cli.__file__.rsplit("/", 2)[0]
try:
    CODE = cli.main(ARGV)
except SystemExit as e:
    CODE = e.code
leave()
enter("exit (exit hooks, worker shutdown)")
sys.exit(CODE)
'''

#: Stage order in the table (any other stage the harness saw follows).
STAGE_ORDER = ["interpreter start", "imports", "cli (argparse, dispatch)", "read inputs", "masks", "scene compile",
               "input checks", "problem build", "worker start", "warp init", "warp kernel load", "solve", "write",
               "other (paths, staging, copies)", "exit (exit hooks, worker shutdown)"]


def prepare(case: Path, work: Path, python: str) -> dict[str, Path]:
    """``compose`` and ``contacts --object-masks`` for ``case`` in ``work`` (kept and reused)."""
    from anchorhoi_sim.bench.real_suite import interaction_of

    verb = interaction_of(case)
    scene, contacts = work / "scene", work / "contacts.json"
    env = _env()
    steps = [(scene / "scene.xml", ["compose", "--static-hoi", str(case / "static_hoi.json"), "--object",
                                    str(case / "object.obj"), "--camera", str(case / "camera.json"),
                                    "--interaction", verb, "--out", str(scene)]),
             (contacts, ["contacts", "--scene", str(scene), "--interaction", verb, "--keypoints",
                         str(case / "keypoints"), "--camera", str(case / "camera.json"), "--object-masks",
                         str(case / "masks"), "--out", str(contacts)])]
    for made, args in steps:
        if not made.exists():
            print(f"preparing: anchorhoi-sim {args[0]} ...", flush=True)
            subprocess.run([python, "-m", "anchorhoi_sim", *args], check=True, env=env, stdout=subprocess.DEVNULL,
                           cwd=work)
    return {"scene": scene, "contacts": contacts}


def track_args(case: Path, inputs: dict[str, Path], out: Path) -> list[str]:
    return ["track", "--scene", str(inputs["scene"]), "--keypoints", str(case / "keypoints"), "--camera",
            str(case / "camera.json"), "--contacts", str(inputs["contacts"]), "--object-masks", str(case / "masks"),
            "--out", str(out), "--overwrite"]


#: Source tree put first on the commands' PYTHONPATH (``--pythonpath``), or None.
PYTHONPATH: str | None = None


def _env() -> dict[str, str]:
    env = {**os.environ, "ANCHORHOI_PROGRESS": "0"}
    if PYTHONPATH:
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [PYTHONPATH, os.environ.get("PYTHONPATH")]))
    return env


def run_timed(argv: list[str], cwd: Path) -> tuple[float, float, float]:
    """Run ``argv`` in ``cwd`` (not this checkout: ``python -c`` and ``-m`` import from the current
    directory first); its wall time (s), start time (epoch s) and CPU time (user + sys of it and its
    children, s). Raises on a failing command."""
    env = _env()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.time()
    t0 = time.perf_counter()
    p = subprocess.run(argv, env=env, capture_output=True, text=True, cwd=cwd)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        raise SystemExit(f"startup_bench: command failed ({p.returncode}): {' '.join(argv)}\n{p.stderr}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, start, cpu


def stage_table(python: str, args: list[str], out: Path) -> tuple[list[tuple[str, float, float]], float, float, str]:
    """One harnessed run: rows ``(stage, wall s, CPU s)``, the whole wall time and CPU (with children),
    and the package directory the interpreter imported."""
    with tempfile.TemporaryDirectory() as tmp:
        timings = Path(tmp) / "timings.json"
        wall, start, cpu = run_timed([python, "-c", HARNESS, str(timings), *args], out.parent)
        got = json.loads(timings.read_text())
    stages = {k: tuple(v) for k, v in got["stages"].items()}
    stages["interpreter start"] = (got["t0_epoch"] - start, 0.0)
    names = [s for s in STAGE_ORDER if s in stages] + sorted(set(stages) - set(STAGE_ORDER))
    rows = [(n, *stages[n]) for n in names]
    log = out / "solver_log.json"
    if log.is_file():
        for k, v in json.loads(log.read_text()).get("stages", {}).items():
            rows.append((f"  solve: {k}", float(v), float("nan")))
    rows.append(("main process (sum of the stages)", got["wall"] + stages["interpreter start"][0], got["cpu"]))
    rows.append(("CPU outside the stages (worker, interpreter start)", float("nan"), cpu - got["cpu"]))
    return rows, wall, cpu, got["package"]


def motion_difference(run: Path, reference: Path) -> dict[str, float]:
    """Max difference (m) of ``run/motion.npz`` from ``reference`` over frames: every site of the scene
    (``run/scene/scene.xml``), the bodies of the motion, the object position, and the object's rotation as
    the displacement of a point at its bounding radius."""
    import mujoco
    import numpy as np

    a, b = np.load(run / "motion.npz"), np.load(reference)
    if a["qpos"].shape != b["qpos"].shape:
        return {"frames": float("inf")}
    model = mujoco.MjModel.from_xml_path(str(run / "scene" / "scene.xml"))
    d = mujoco.MjData(model)

    def sites(qpos):
        out = np.empty((len(qpos), model.nsite, 3))
        for t, q in enumerate(qpos):
            d.qpos[:] = q
            mujoco.mj_kinematics(model, d)
            out[t] = d.site_xpos
        return out

    qa, qb = a["object_quat"], b["object_quat"]          # w, x, y, z: the angle of conj(qa) qb
    w = np.sum(qa * qb, axis=1)
    v = qa[:, :1] * qb[:, 1:] - qb[:, :1] * qa[:, 1:] - np.cross(qa[:, 1:], qb[:, 1:])
    angle = 2 * np.arctan2(np.linalg.norm(v, axis=1), np.abs(w))
    obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")
    radius = float(max((model.geom_rbound[g] for g in range(model.ngeom) if model.geom_bodyid[g] == obj),
                       default=1.0))
    return {"sites": float(np.abs(sites(a["qpos"]) - sites(b["qpos"])).max()),
            "bodies": float(np.abs(a["body_pos"] - b["body_pos"]).max()),
            "object position": float(np.abs(a["object_pos"] - b["object_pos"]).max()),
            "object rotation at its radius": float(angle.max() * radius)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("case", nargs="?", default=str(DEFAULT_CASE), help="a real case directory (with masks/)")
    ap.add_argument("--python", default=sys.executable, help="interpreter that runs the command (default this one)")
    ap.add_argument("--pythonpath", metavar="DIR", help="a source tree to run instead of the installed package "
                    "(put first on PYTHONPATH; e.g. a git archive of the commit before)")
    ap.add_argument("--work", help="where the prepared scene, contacts and runs live (default a temporary directory)")
    ap.add_argument("--repeat", type=int, default=5, help="whole-command runs (default 5)")
    ap.add_argument("--reference", help="a motion.npz to compare the run's motion with (0.1 mm tolerance)")
    ap.add_argument("--json", help="also write the numbers to this JSON file")
    args = ap.parse_args(argv)
    global PYTHONPATH
    PYTHONPATH = str(Path(args.pythonpath).absolute()) if args.pythonpath else None
    case = Path(args.case).absolute()
    if not (case / "masks").is_dir():
        print(f"startup_bench: {case}: not a case directory with masks/", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory(prefix="startup_bench_") as tmp:
        work = Path(args.work).absolute() if args.work else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        inputs = prepare(case, work, args.python)
        out = work / "run_bench"
        cmd = track_args(case, inputs, out)
        rows, h_wall, h_cpu, package = stage_table(args.python, cmd, out)
        print(f"\nstages of one run ({args.python}, package {package})")
        print(f"{'stage':44s} {'wall s':>8s} {'CPU s':>8s}")
        for name, wall, cpu in rows:
            print(f"{name:44s} {wall:8.2f} {cpu:8.2f}".replace("nan", "  -"))
        print(f"{'whole (harnessed)':44s} {h_wall:8.2f} {h_cpu:8.2f}")
        walls, cpus = [], []
        for _ in range(args.repeat):
            w, _, c = run_timed([args.python, "-m", "anchorhoi_sim", *cmd], work)
            walls.append(w)
            cpus.append(c)
        print(f"\nwhole command, {args.repeat} runs: wall median {statistics.median(walls):.2f} s "
              f"(min {min(walls):.2f}, max {max(walls):.2f}); CPU median {statistics.median(cpus):.2f} s "
              f"(user + sys, worker included)")
        print(f"load average now: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
        diff = None
        if args.reference:
            diff = motion_difference(out, Path(args.reference))
            worst = max(diff.values())
            print("\nmotion against " + args.reference + ": " +
                  ", ".join(f"{k} {1000 * v:.4f} mm" for k, v in diff.items()) +
                  f" -> {'UNCHANGED' if worst <= TOLERANCE else 'CHANGED'} (tolerance {1000 * TOLERANCE:.1f} mm)")
        if args.json:
            Path(args.json).write_text(json.dumps({"stages": rows, "walls": walls, "cpus": cpus,
                                                   "difference_m": diff}, indent=1) + "\n")
        return 0 if diff is None or max(diff.values()) <= TOLERANCE else 1


if __name__ == "__main__":
    sys.exit(main())
