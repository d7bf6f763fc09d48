"""Print the scene builder's acceptance numbers (issue: scene builder).

    python examples/scene_numbers.py [--real ../shared/real/plasticbox_000] [--keep DIR]

Builds the default 1.75 m mannequin scene with the bundled box, checks it from another working
directory, parses it with dm_control, round-trips it through MjSpec, builds a mannequin of another
height and one from a posed skeleton, and (when present) the real scanned mesh twice (cold, cached).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import mujoco  # noqa: E402

from anchorhoi_sim.avatar.mannequin import mannequin  # noqa: E402
from anchorhoi_sim.bench.workdir import work_directory  # noqa: E402
from anchorhoi_sim.demo import bundled_object  # noqa: E402
from anchorhoi_sim.model.scene import write_scene  # noqa: E402
from anchorhoi_sim.model.validate import check_scene  # noqa: E402
from anchorhoi_sim.objects import load_object  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def row(name: str, value: str, target: str, ok: bool | None) -> None:
    flag = "" if ok is None else ("PASS" if ok else "FAIL")
    print(f"  {name:<46} {value:>16}   {target:<18} {flag}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--real", default=str(REPO.parent / "shared" / "real" / "plasticbox_000"))
    ap.add_argument("--keep", metavar="DIR", help="build the scenes here and keep them (default: a temporary "
                                                 "directory, removed at the end)")
    args = ap.parse_args()
    with work_directory(Path(args.keep).resolve() if args.keep else None, "scene_numbers-") as work:
        measure(work, Path(args.real))


def measure(work: Path, real: Path) -> None:
    """Build the scenes under ``work`` and print one row per quantity."""
    cache = work / "cache"
    print(f"{'quantity':<48} {'measured':>16}   {'target':<18}")

    t0 = time.perf_counter()
    asset = load_object(bundled_object("box"), density=500.0, cache_dir=cache)
    info = write_scene(mannequin(1.75), asset, work / "default")
    build_s = time.perf_counter() - t0
    os.chdir(tempfile.gettempdir())
    rep = check_scene(info.scene_xml, steps=1000)
    row("default scene build time (s)", f"{build_s:.2f}", "", None)
    row("loads from another cwd, 1000 steps finite", str(rep.finite_after_steps), "True", rep.finite_after_steps)
    row("human mass (kg)", f"{rep.human_mass_kg:.2f}", "55-90", 55 <= rep.human_mass_kg <= 90)
    row("non-excluded human-human contacts at rest", str(rep.self_contacts_not_excluded), "0",
        rep.self_contacts_not_excluded == 0)
    row("human-floor penetration at rest (mm)", f"{rep.max_floor_penetration_mm:.3f}", "<= 1",
        rep.max_floor_penetration_mm <= 1.0)

    from dm_control import mjcf

    root = mjcf.from_path(str(info.scene_xml))
    row("dm_control.mjcf bodies parsed", str(len(root.find_all("body"))), str(info.nbody - 1),
        len(root.find_all("body")) == info.nbody - 1)

    spec = mujoco.MjSpec.from_file(str(info.scene_xml))
    again = work / "default" / "roundtrip.xml"
    again.write_text(spec.to_xml())
    m1 = mujoco.MjModel.from_xml_path(str(info.scene_xml))
    m2 = mujoco.MjModel.from_xml_path(str(again))
    same = (m1.nq, m1.nv, m1.nbody) == (m2.nq, m2.nv, m2.nbody) and \
        [m1.body(i).name for i in range(m1.nbody)] == [m2.body(i).name for i in range(m2.nbody)]
    row("round trip nq/nv/nbody/body names equal", f"{m1.nq}/{m1.nv}/{m1.nbody}", "equal", same)
    mjx = mujoco.MjModel.from_xml_path(str(work / "default" / "scene_mjx.xml"))
    row("MJX variant explicit pairs", str(mjx.npair), "> 0", mjx.npair > 0)

    for h in (1.55, 1.95):
        a = mannequin(h)
        i2 = write_scene(a, asset, work / f"h{h}")
        r2 = check_scene(i2.scene_xml, steps=200)
        row(f"mannequin {h} m: height / mass / self-contacts", f"{a.height:.3f}/{r2.human_mass_kg:.1f}/"
            f"{r2.self_contacts_not_excluded}", "", None)

    if (real / "object.obj").is_file():
        times = []
        for _ in range(2):
            t0 = time.perf_counter()
            scan = load_object(real / "object.obj", cache_dir=cache)
            times.append(time.perf_counter() - t0)
        row("real scan first build (s)", f"{times[0]:.1f}", "< 60", times[0] < 60)
        row("real scan cached build (s)", f"{times[1]:.2f}", "< 5", times[1] < 5)
        row("real scan hulls / mass (kg)", f"{len(scan.hulls)}/{scan.mass:.2f}", "", None)
        skel = json.loads((real / "static_hoi.json").read_text())["human"]["joints3d"]
        a = mannequin(skeleton=skel)
        row("mannequin from real skeleton: height (m)", f"{a.height:.3f}", "", None)
    else:
        print(f"  (real scan not found at {real}; skipped)")


if __name__ == "__main__":
    main()
