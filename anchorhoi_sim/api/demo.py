"""The demo's inputs as plain objects: what ``anchorhoi-sim demo`` hands the pipeline.

The built-in 1.75 m mannequin seated on the bundled chair stands up and sits down again (the scripted
``sit`` benchmark scenario, the hidden ground truth); its frame 0 is handed over as a static HOI (3D
joints and the object pose) and its anchor keypoints are rendered through a camera (3 px noise,
occlusion, dropped frames). No licensed assets, no downloads.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from anchorhoi_sim.errors import InputError

if TYPE_CHECKING:
    from anchorhoi_sim.compose.inputs import StaticHOI
    from anchorhoi_sim.keypoints.camera import PinholeCamera
    from anchorhoi_sim.keypoints.openpose import KeypointSequence
    from anchorhoi_sim.objects.load import ObjectAsset


@dataclass(frozen=True, eq=False)
class DemoInputs:
    """Inputs of the demo pipeline.

    Attributes:
        object: the bundled chair (scaled so the mannequin sits with its feet flat).
        static_hoi: frame 0: 3D joints by SMPL-X name (m, Z-up) and the object pose.
        keypoints: OpenPose COCO-18 keypoints ``xy`` ``(T, 18, 2)`` px, ``conf`` ``(T, 18)``.
        camera: the OpenCV camera that saw them.
        interaction: the contact regions' verb (``"sit"``).
        fps: frames per second.
        ground_truth: ``(T, nq)`` the scripted qpos the keypoints were rendered from.
    """

    object: ObjectAsset
    static_hoi: StaticHOI
    keypoints: KeypointSequence
    camera: PinholeCamera
    interaction: str
    fps: float
    ground_truth: NDArray[np.float64]


def demo_inputs(frames: int = 150) -> DemoInputs:
    """Script the demo's ``sit`` scenario over ``frames`` frames (10-3000, at 30 fps) and return its inputs."""
    from anchorhoi_sim.api.scene import private_directory
    from anchorhoi_sim.bench.render import render_keypoints
    from anchorhoi_sim.bench.scenarios import make_scenario
    from anchorhoi_sim.compose.inputs import static_hoi_from_dict
    from anchorhoi_sim.demo import DEMO_COLLISION, DEMO_INTERACTION, DEMO_SCENARIO

    if not (isinstance(frames, (int, np.integer)) and 10 <= frames <= 3000):
        raise InputError("frames", f"must be an integer between 10 and 3000, got {frames!r}")
    with private_directory("demo") as tmp:
        sc = make_scenario(DEMO_SCENARIO, tmp / "ground_truth", frames=int(frames), collision=DEMO_COLLISION)
    seq, _ = render_keypoints(sc.model, sc.qpos, sc.camera)
    hoi = static_hoi_from_dict(sc.static_hoi(), "demo static HOI")
    return DemoInputs(sc.asset, hoi, seq, sc.camera, DEMO_INTERACTION, float(sc.fps), np.array(sc.qpos))
