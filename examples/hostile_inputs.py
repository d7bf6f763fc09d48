"""Replay the hostile inputs, races and interruptions of the hostile-input issue and the generated suite;
print what the promises are measured by.

    python examples/hostile_inputs.py [--keep DIR] [--skip-generated] [--timeout 60]

Each case of the issue runs as its own ``python -m anchorhoi_sim.cli ...`` process (stopped after
``--timeout`` seconds, a hang); its peak memory is the child's ``ru_maxrss`` (``os.wait4``). Counted:
tracebacks (``Traceback`` on stderr), user files lost (a file a case made that is gone or changed
afterwards), hangs, and broken promises (the case's own check: exit status, one stderr line, what must
or must not be written). The generated suite (:mod:`anchorhoi_sim.bench.hostile`, over 1,500 cases)
runs in one child process. Timings are wall-clock on this machine.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from anchorhoi_sim.bench.hostile import Kit, make_kit  # noqa: E402

CLI = [sys.executable, "-m", "anchorhoi_sim.cli"]


@dataclass
class Result:
    name: str
    code: int | None = None
    seconds: float = 0.0
    peak_mb: float = 0.0
    traceback: bool = False
    hang: bool = False
    lost: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)


def run(argv: list[str], *, cwd: Path | None = None, env: dict | None = None, timeout: float = 60.0,
        during=None, command: list[str] = CLI, stdout=None) -> tuple[int | None, str, float, float, bool]:
    """``(exit status, stderr, seconds, peak MB, hung)`` of one ``command + argv`` process (its own
    ``ru_maxrss``, from ``os.wait4``); ``during(proc)`` runs while it does."""
    t0 = time.monotonic()
    with tempfile.TemporaryFile() as err:
        proc = subprocess.Popen(command + argv, cwd=cwd, env={**os.environ, **(env or {})},
                                stdout=stdout or subprocess.DEVNULL, stderr=err)
        if during is not None:
            during(proc)
        hung = False
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.monotonic() - t0 > timeout:
                hung = True
                proc.kill()
                pid, status, usage = os.wait4(proc.pid, 0)
                break
            time.sleep(0.02)
        proc.returncode = os.waitstatus_to_exitcode(status)
        err.seek(0)
        text = err.read().decode("utf-8", "replace")
    return (None if hung else proc.returncode), text, time.monotonic() - t0, usage.ru_maxrss / 1024.0, hung


def user_files(*paths: Path) -> dict[str, bytes]:
    return {str(p): p.read_bytes() for p in paths}


def lost(files: dict[str, bytes]) -> list[str]:
    return [k for k, v in files.items() if not Path(k).is_file() or Path(k).read_bytes() != v]


def strays(d: Path) -> list[str]:
    return [p.name for p in d.rglob("*") if ".partial-" in p.name or ".old-" in p.name]


def one_line_2(code, err) -> list[str]:
    lines = err.strip().splitlines()
    out = [] if code == 2 else [f"exit {code}"]
    if len(lines) != 1:
        out.append(f"{len(lines)} stderr lines")
    return out


def issue_cases(kit: Kit, w: Path, timeout: float) -> list[Result]:
    K = kit
    results: list[Result] = []

    def case(name: str, argv: list[str], *, cwd=None, env=None, expect_2=True, keep: dict | None = None,
             absent: list[Path] = (), during=None, check=None) -> None:
        code, err, secs, mb, hung = run(argv, cwd=cwd, env=env, timeout=timeout, during=during)
        r = Result(name, code, secs, mb, "Traceback" in err, hung)
        r.lost = lost(keep or {})
        if expect_2:
            r.problems += one_line_2(code, err)
        r.problems += [f"{p.name} written" for p in absent if p.exists()]
        if check is not None:
            r.problems += check(code, err)
        results.append(r)
        print(f"  {name}: exit {code}, {secs:.1f} s, {mb:.0f} MB{'  ' + '; '.join(r.problems) if r.problems else ''}",
              flush=True)

    # relative run paths and a run planted under $TMPDIR
    planted = w / "tmpdir"
    shutil.copytree(K.run, planted / "run")
    (planted / "run" / "scene" / "scene.xml").write_text("<mujoco><planted/></mujoco>")
    (w / "rel").mkdir()
    shutil.copytree(K.run, w / "rel" / "run", symlinks=True)
    case("check run/ (relative, planted $TMPDIR/run)", ["check", "run"], cwd=w / "rel", env={"TMPDIR": str(planted)},
         expect_2=False, check=lambda c, e: ([] if c in (0, 1) and str(planted) not in e else [f"exit {c}: {e[-200:]}"]))
    case("export run (relative, planted $TMPDIR/run)", ["export", "run", "--format", "csv", "--out", "m.csv"],
         cwd=w / "rel", env={"TMPDIR": str(planted)}, expect_2=False,
         check=lambda c, e: [] if c == 0 and (w / "rel" / "m.csv").is_file() else [f"exit {c}"])

    # a directory created at --out while build writes
    race = w / "race_scene"

    def make_dir_meanwhile(proc) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end and proc.poll() is None:
            if any(p.name.startswith(".race_scene.partial-") for p in w.iterdir()):
                race.mkdir()
                (race / "thesis.tex").write_text("made while build was writing\n")
                return
            time.sleep(0.005)

    case("build: --out created mid-write", ["build", "--object", str(K.mesh), "--out", str(race)],
         during=make_dir_meanwhile, expect_2=False,
         check=lambda c, e: [] if (race / "thesis.tex").is_file() else ["the user's directory was replaced"])
    if (race / "thesis.tex").is_file():
        results[-1].lost = lost({str(race / "thesis.tex"): b"made while build was writing\n"})

    # --overwrite trusts only our manifests
    fake = w / "fake"
    fake.mkdir()
    (fake / "anchorhoi_sim.json").write_text("{}")
    (fake / "thesis.tex").write_text("years of work\n")
    case("build --overwrite over {} manifest + thesis.tex", ["build", "--object", str(K.mesh), "--out", str(fake),
                                                             "--overwrite"], keep=user_files(fake / "thesis.tex"))
    ours = w / "ours_run"
    shutil.copytree(K.run, ours, symlinks=True)
    (ours / "notes.txt").write_text("mine\n")
    case("track --overwrite over our run + a user file", ["track", "--scene", str(K.scene), "--keypoints",
         str(K.keypoints), "--camera", str(K.camera), "--out", str(ours), "--overwrite"],
         keep=user_files(ours / "notes.txt"))
    run_copy = w / "run_copy"
    shutil.copytree(K.run, run_copy, symlinks=True)
    case("export obj --out RUN --overwrite", ["export", str(run_copy), "--format", "obj", "--out", str(run_copy),
                                              "--overwrite"], keep=user_files(run_copy / "motion.npz"))
    for fmt, name in (("csv", "motion.csv"), ("npz", "motion.npz")):
        f = w / name
        f.write_text("a user's file\n")
        case(f"export {fmt} --overwrite over a user's file", ["export", str(K.run), "--format", fmt, "--out", str(f),
                                                              "--overwrite"], keep=user_files(f))
    v = w / "holiday.mp4"
    v.write_bytes(b"a user's video")
    case("replay --video --overwrite over a user's file", ["replay", str(K.run), "--video", str(v), "--overwrite"],
         keep=user_files(v))
    c = w / "contacts.json"
    c.write_text("{}")
    case("contacts --out --overwrite over a user's file", ["contacts", "--scene", str(K.scene), "--interaction",
         "carry", "--out", str(c), "--overwrite"], keep=user_files(c))

    # tracebacks of the issue
    deep = w / "deep.json"
    deep.write_text("[" * 200_000)
    case("camera: 200k nested brackets", ["track", "--scene", str(K.scene), "--keypoints", str(K.keypoints),
                                          "--camera", str(deep), "--out", str(w / "o1")], absent=[w / "o1"])
    huge = w / "huge.json"
    cam = json.loads(K.camera.read_text())
    huge.write_text(json.dumps(cam).replace('"width": 640', '"width": ' + "9" * 5000))
    case("camera: 5000-digit integer", ["build", "--object", str(K.mesh), "--camera", str(huge),
                                        "--out", str(w / "o2")], absent=[w / "o2"])
    for tag, data in (("EOFError", b"PK\x03\x04"), ("BadZipFile", b"PK\x05\x06" + b"\x00" * 30),
                      ("zlib.error", _corrupt_deflated()), ("TypeError", _scalar_npz())):
        p = w / f"params_{tag}.npz"
        p.write_bytes(data)
        case(f"--smplx-params .npz ({tag})", ["compose", "--smplx-params", str(p), "--object", str(K.mesh),
                                              "--out", str(w / "o3")], absent=[w / "o3"])
    case("--out under /proc", ["build", "--object", str(K.mesh), "--out", "/proc/x"])
    one = w / "one.obj"
    one.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    case("one-triangle OBJ", ["build", "--object", str(one), "--out", str(w / "o4")], absent=[w / "o4"])
    inside = w / "inside_scene"
    shutil.copytree(K.scene, inside)
    case("track --scene . --out run (inside the scene)", ["track", "--scene", ".", "--keypoints", str(K.keypoints),
         "--camera", str(K.camera), "--out", "run", "--iterations", "1"], cwd=inside, expect_2=False,
         check=lambda c, e: [] if c == 0 and not (inside / "run" / "scene" / "run").exists() else [f"exit {c}"])
    big = w / "big_qpos"
    shutil.copytree(K.run, big, symlinks=True)
    from anchorhoi_sim.motion import load_motion, save_motion

    m = load_motion(big / "motion.npz")
    m.qpos[:, 0] = 1e308
    os.unlink(big / "motion.npz")
    save_motion(m, big / "motion.npz")
    case("check: qpos 1e308", ["check", str(big)], absent=[big / "report.json"])
    case("build --mass 1e308", ["build", "--object", str(K.mesh), "--mass", "1e308", "--out", str(w / "o5")],
         absent=[w / "o5"])
    case("contacts --num-object-points 100000000", ["contacts", "--scene", str(K.scene), "--interaction", "carry",
         "--num-object-points", "100000000", "--out", str(w / "o6.json")], absent=[w / "o6.json"])
    rj = w / "report_dir_run"
    shutil.copytree(K.run, rj, symlinks=True)
    (rj / "report.json").mkdir()
    case("check: report.json is a directory", ["check", str(rj)], absent=[rj / "report.html"])

    # time and memory from small inputs
    pairs = json.loads(K.contacts.read_text())
    for n in (2200, 10_500):
        many = dict(pairs, pairs=(pairs["pairs"] * (n // max(1, len(pairs["pairs"])) + 1))[:n])
        p = w / f"contacts_{n}.json"
        p.write_text(json.dumps(many))
        case(f"track with {n} contact pairs", ["track", "--scene", str(K.scene), "--keypoints", str(K.keypoints),
             "--camera", str(K.camera), "--contacts", str(p), "--out", str(w / f"run_{n}"), "--iterations", "2"],
             expect_2=False, check=lambda c, e: [] if c == 0 and "subsampled" in e else [f"exit {c}"])
    soup = w / "soup.ply"
    _soup(soup, 3000)
    case("build: 3,000-triangle soup PLY", ["build", "--object", str(soup), "--out", str(w / "o7"),
                                            "--max-hulls", "4"], absent=[w / "o7"])
    fifo = w / "camera_fifo.json"
    os.mkfifo(fifo)
    case("--camera is a FIFO", ["build", "--object", str(K.mesh), "--camera", str(fifo), "--out", str(w / "o8")])
    case("--camera is /dev/zero", ["build", "--object", str(K.mesh), "--camera", "/dev/zero", "--out", str(w / "o9")])
    pkl = w / "model.pkl"
    pkl.write_bytes(b"\x80\x02cbuiltins\nbytearray\nJ\x00\x00\x00\x7f\x85R.")
    case(f"SMPL-X pickle of {pkl.stat().st_size} bytes asking for 2 GB",
         ["build", "--avatar", "smplx", "--smplx-model", str(pkl), "--object", str(K.mesh), "--out", str(w / "o10")])

    # odd input silently accepted before
    bones = w / "bones.json"
    bones.write_text('{"left_knee": true}')
    case("bone length true", ["build", "--object", str(K.mesh), "--bone-lengths", str(bones), "--out", str(w / "o11")])
    hoi = json.loads(K.static_hoi.read_text())
    hoi["human"]["joints3d"]["pelvis"] = [1e308, 0, 0]
    hp = w / "hoi_1e308.json"
    hp.write_text(json.dumps(hoi))
    case("static HOI position 1e308", ["compose", "--static-hoi", str(hp), "--object", str(K.mesh),
                                       "--out", str(w / "o12")])
    cam["t"] = [1e308, 0, 0]
    cp = w / "cam_1e308.json"
    cp.write_text(json.dumps(cam))
    case("camera t 1e308", ["build", "--object", str(K.mesh), "--camera", str(cp), "--out", str(w / "o13")])
    zero = w / "kp_zero"
    zero.mkdir()
    for f in sorted(K.keypoints.iterdir()):
        (zero / f.name).write_text(json.dumps({"people": [{"pose_keypoints_2d": [0.0] * 54}]}))
    case("track with no usable keypoint", ["track", "--scene", str(K.scene), "--keypoints", str(zero), "--camera",
                                           str(K.camera), "--out", str(w / "o14")], absent=[w / "o14"])

    # interruption: kill -9 while staging, then a rerun
    frames = w / "frames"
    run(["export", str(K.run), "--format", "obj", "--out", str(frames)], timeout=timeout)
    for point in ("staging appears", "after the replacement"):
        first = json.loads((frames / "anchorhoi_sim.json").read_text())["id"]

        def kill_at(proc, point=point, first=first) -> None:
            end = time.monotonic() + timeout
            while time.monotonic() < end and proc.poll() is None:
                if point == "staging appears":
                    hit = any(p.name.startswith(".frames.partial-") for p in w.iterdir())
                else:
                    try:
                        hit = json.loads((frames / "anchorhoi_sim.json").read_text())["id"] != first
                    except (OSError, ValueError):
                        hit = False
                if hit:
                    proc.send_signal(signal.SIGKILL)
                    return
                time.sleep(0.002)

        case(f"kill -9 at '{point}', then rerun", ["export", str(K.run), "--format", "obj", "--out", str(frames),
             "--overwrite"], during=kill_at, expect_2=False, check=lambda c, e: [])
        code, err, secs, mb, hung = run(["export", str(K.run), "--format", "obj", "--out", str(frames), "--overwrite"],
                                        timeout=timeout)
        r = results[-1]
        r.peak_mb = max(r.peak_mb, mb)
        if code != 0:
            r.problems.append(f"rerun exit {code}")
        if strays(w):
            r.problems.append(f"stray siblings {strays(w)}")
    return results


def _soup(path: Path, n: int) -> None:
    import trimesh

    v = np.random.default_rng(0).random((3 * n, 3)) * 0.4
    trimesh.Trimesh(v, np.arange(3 * n).reshape(-1, 3), process=False).export(path)


def _corrupt_deflated() -> bytes:
    import io
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("transl.npy", np.lib.format.header_data_from_array_1_0(np.zeros(3)).__repr__().encode() * 50)
    data = bytearray(buf.getvalue())
    data[60:70] = b"\xff" * 10
    return bytes(data)


def _scalar_npz() -> bytes:
    import io

    buf = io.BytesIO()
    np.savez(buf, global_orient=np.array("x"), body_pose=np.zeros(63), transl=np.zeros(3))
    return buf.getvalue()


_SUITE = r"""
import json, os, resource, shutil, sys, time
from pathlib import Path
os.environ["ANCHORHOI_WORKERS"] = "0"
from anchorhoi_sim.bench.hostile import Kit, check_outcome, generate_cases, run_case, snapshot
root, work = Path(sys.argv[1]), Path(sys.argv[2])
kit = Kit(root, root / "scene", root / "run", root / "camera.json", root / "keypoints", root / "contacts.json",
          root / "static_hoi.json", root / "box.obj", root / "smplx_params.json")
before = kit.tree()
cases = generate_cases(kit)
broken, tracebacks, slowest = [], 0, 0.0
for i, case in enumerate(cases):
    d = work / f"c{i}"
    d.mkdir()
    argv = case.argv(d)
    snap = snapshot(d)
    t = time.monotonic()
    out = run_case(argv)
    slowest = max(slowest, time.monotonic() - t)
    tracebacks += out.traceback is not None
    problems = check_outcome(out, snap, snapshot(d), case.named(argv, d))
    if problems:
        broken.append(case.name + ": " + "; ".join(problems))
    shutil.rmtree(d, ignore_errors=True)
print(json.dumps({"cases": len(cases), "broken": broken, "tracebacks": tracebacks, "slowest_s": slowest,
                  "kit_changed": kit.tree() != before}))
"""


def generated_suite(kit: Kit, w: Path, timeout: float) -> tuple[Result, dict]:
    """The generated suite in one child process: its counts and its peak memory."""
    work = w / "generated"
    work.mkdir()
    with tempfile.TemporaryFile() as out:
        code, err, secs, mb, hung = run(["-c", _SUITE, str(kit.root), str(work)], command=[sys.executable],
                                        timeout=max(timeout, 600), stdout=out)
        out.seek(0)
        lines = out.read().decode().strip().splitlines()
    info = json.loads(lines[-1]) if lines else {"cases": 0, "broken": [f"no summary: {err[-300:]}"], "tracebacks": 0}
    r = Result(f"generated suite ({info['cases']} cases, one process)", code, secs, mb, info["tracebacks"] > 0, hung)
    r.problems = info["broken"][:5] + (["the kit changed"] if info.get("kit_changed") else [])
    return r, info


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--keep", metavar="DIR", help="work in DIR (kept) instead of a temporary directory")
    ap.add_argument("--skip-generated", action="store_true", help="only the issue's cases")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds after which a case counts as a hang")
    args = ap.parse_args()
    w = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="hostile_"))
    w.mkdir(parents=True, exist_ok=True)
    try:
        print("making the valid inputs ...", flush=True)
        kit = make_kit(w / "kit")
        print("the issue's cases (one process each):", flush=True)
        (w / "cases").mkdir(exist_ok=True)
        results = issue_cases(kit, w / "cases", args.timeout)
        info = None
        if not args.skip_generated:
            print("the generated suite ...", flush=True)
            r, info = generated_suite(kit, w, args.timeout)
            results.append(r)
        print()
        print(f"{'case':58s} {'exit':>4s} {'s':>6s} {'peak MB':>8s}  ok")
        for r in results:
            ok = not (r.traceback or r.hang or r.lost or r.problems)
            print(f"{r.name[:58]:58s} {str(r.code):>4s} {r.seconds:6.1f} {r.peak_mb:8.0f}  "
                  f"{'yes' if ok else 'NO: ' + '; '.join(r.problems + r.lost)[:120]}")
        print()
        peak = max(r.peak_mb for r in results)
        issue = [r for r in results if not r.name.startswith("generated")]
        print(f"issue cases                  {len(issue)}")
        if info is not None:
            print(f"generated cases              {info['cases']} (broken promises: {len(info['broken'])})")
        tracebacks = sum(r.traceback for r in issue) + (info["tracebacks"] if info else 0)
        print(f"tracebacks                   {tracebacks}")
        print(f"user files lost              {sum(len(r.lost) for r in results)}")
        print(f"hangs > {args.timeout:g} s                {sum(r.hang for r in results)}")
        print(f"broken promises              {sum(bool(r.problems) for r in issue) + (len(info['broken']) if info else 0)}")
        print(f"peak memory (ru_maxrss)      {peak:.0f} MB (largest child)")
        bad = any(r.traceback or r.hang or r.lost or r.problems for r in results) or peak >= 2048
        return 1 if bad else 0
    finally:
        if not args.keep:
            shutil.rmtree(w, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
