"""Tuning constants of compose (units in the names or comments)."""

from anchorhoi_sim.model.object import OBJECT_BODY  # noqa: F401  (re-exported)
from anchorhoi_sim.model.scene import STATIC_KEY  # noqa: F401  (re-exported)

#: Geman–McClure scale of the reprojection residual, pixels.
REPROJ_SIGMA_PX = 50.0

#: Pose-prior weights (residual units per unit of q / range): pixels for 2D fits, metres for 3D fits.
PRIOR_WEIGHT_PX = 5.0

PRIOR_WEIGHT_M = 0.005

#: Geman–McClure scale (m) of the 3D site fit to triangulated keypoints (initialisation only).
TRIANGULATED_SIGMA_M = 0.10

#: Minimum keypoint confidence used.
MIN_CONFIDENCE = 0.05

#: Penetration: residual below this signed distance (m); stop when the deepest is below the tolerance.
PENETRATION_MARGIN = 0.001

PENETRATION_TOL = 0.002

#: Penetration weights: metres of joint error per metre of penetration (3D fits) and pixels per
#: metre (2D fits); multiplied by PENETRATION_GROWTH on every round (at most PENETRATION_ROUNDS).
PENETRATION_WEIGHT_M = 10.0

PENETRATION_WEIGHT_PX = 3000.0

PENETRATION_GROWTH = 4.0

PENETRATION_ROUNDS = 4

#: A mannequin built from a static HOI's joints whose lowest piece stands at most this high (m) over
#: the floor gets that much sole, so its feet stand on the floor where the joints put them.
SOLE_FIT_MAX = 0.05

#: Refits of that sole at most (each adds the gap still left; a tilted foot's lowest point rises less).
SOLE_FIT_ROUNDS = 3

#: Pairs farther than this are not even measured (m).
DISTANCE_CUTOFF = 0.05

MAX_ITER = 200

#: Torso keypoints used to initialise the multi-view fit.
TORSO_KEYPOINTS = ("neck", "rshoulder", "lshoulder", "rhip", "lhip", "midhip")

#: Gap (m) between the human and an object placed in front of it when no pose is known.
FRONT_GAP = 0.30
