"""``anchorhoi-sim demo``: the embedded default, end to end, on the built-in mannequin and the bundled
box (no licensed assets, no downloads)."""

from __future__ import annotations

import time
from importlib import resources
from pathlib import Path

from anchorhoi_sim.errors import InputError


def bundled_object(name: str = "box") -> Path:
    """Path of a mesh shipped with the package (``box`` or ``chair``), metres."""
    path = Path(str(resources.files("anchorhoi_sim.data").joinpath("objects", f"{name}.obj")))
    if not path.is_file():
        raise InputError(path, "bundled object is missing from the installation")
    return path


def run_demo(out: str | Path, overwrite: bool = False) -> int:
    """Build and check the default scene into ``out``; print where it is and the pass/fail summary."""
    from anchorhoi_sim.avatar.mannequin import mannequin
    from anchorhoi_sim.model.scene import write_scene
    from anchorhoi_sim.model.validate import check_scene
    from anchorhoi_sim.objects import load_object

    t0 = time.perf_counter()
    print("[1/3] building the 1.75 m mannequin", flush=True)
    avatar = mannequin()
    print("[2/3] loading the bundled box and writing the scene", flush=True)
    asset = load_object(bundled_object("box"), density=500.0, progress=True)
    info = write_scene(avatar, asset, Path(out), overwrite=overwrite)
    print("[3/3] checking the scene (keyframe contacts, 1000 simulation steps)", flush=True)
    report = check_scene(info.scene_xml)
    checks = {
        "loads and steps 1000 times without NaN": report.finite_after_steps,
        f"human mass {report.human_mass_kg:.1f} kg within 55-90 kg": 55.0 <= report.human_mass_kg <= 90.0,
        "no human-human contact at rest (beyond excluded pairs)": report.self_contacts_not_excluded == 0,
        f"floor penetration {report.max_floor_penetration_mm:.2f} mm <= 1 mm": report.max_floor_penetration_mm <= 1.0,
    }
    print(f"\nscene: {info.scene_xml}")
    print(f"       nq={report.nq} nv={report.nv} nbody={report.nbody}, object {report.object_mass_kg:.2f} kg")
    for text, ok in checks.items():
        print(f"  {'PASS' if ok else 'FAIL'}  {text}")
    print(f"done in {time.perf_counter() - t0:.1f} s")
    return 0 if all(checks.values()) else 1
