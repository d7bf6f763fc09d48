"""The Python API: the pipeline as functions on in-memory objects, files only at ``save``/``load``.

::

    scene = build_scene(load_object("chair.obj"), camera=read_camera("cam.json"))    # -> Scene
    hoi = compose_hoi(read_static_hoi("static_hoi.json"), scene)                      # -> ComposedHOI
    contacts = extract_contacts(hoi, "sit")                                           # -> ContactSet
    result = track_motion(hoi.scene, read_openpose_dir("keypoints/"), contacts=contacts)  # -> TrackResult
    report = check(result)                                                            # -> Report
    export_motion(result, "npz", "motion_smplx.npz"); result.save("run"); report.save("run")

Each function is a layer over the library functions the matching ``anchorhoi-sim`` command calls
(``build``, ``compose``, ``contacts``, ``track``, ``check``, ``export``, ``replay --video``), and a saved result is the
directory that command writes. Bad input raises :class:`~anchorhoi_sim.errors.InputError`.
"""

from anchorhoi_sim.api.demo import DemoInputs as DemoInputs, demo_inputs as demo_inputs
from anchorhoi_sim.api.run import (
    Report as Report,
    TrackResult as TrackResult,
    check as check,
    export_formats as export_formats,
    export_motion as export_motion,
    render_video as render_video,
    track_motion as track_motion,
)
from anchorhoi_sim.api.scene import (
    ComposedHOI as ComposedHOI,
    Scene as Scene,
    build_scene as build_scene,
    compose_hoi as compose_hoi,
    extract_contacts as extract_contacts,
)

__all__ = ["DemoInputs", "demo_inputs", "Report", "TrackResult", "check", "export_formats", "export_motion",
           "render_video", "track_motion", "ComposedHOI", "Scene", "build_scene", "compose_hoi", "extract_contacts"]
