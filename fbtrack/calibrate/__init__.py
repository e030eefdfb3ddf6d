"""Camera calibration from chequerboard and ChArUco photographs (``fbtrack calibrate``).

One module per job: :mod:`~fbtrack.calibrate.boards` (finding a board in a photo),
:mod:`~fbtrack.calibrate.intrinsics` (a camera's intrinsics and their covariance),
:mod:`~fbtrack.calibrate.survey` (its tunnel pose from a board at a surveyed pose),
:mod:`~fbtrack.calibrate.rig_check` (the cameras against the rig file; a video's size),
:mod:`~fbtrack.calibrate.stage` (the experiment and folder commands, the only one that draws) and
:mod:`~fbtrack.calibrate.one_camera` (one camera without an experiment file). The names used
elsewhere are re-exported here.
"""

from fbtrack.calibrate.boards import (
    board_object_points,
    canonical_corner_order,
    charuco_board,
    find_board,
    object_points,
)
from fbtrack.calibrate.intrinsics import (
    INTRINSIC_NAMES,
    IntrinsicResult,
    calibrate_intrinsics,
    intrinsics_covariance,
)
from fbtrack.calibrate.rig_check import (
    RIG_TOLERANCE,
    CalibrationWarning,
    RigTolerance,
    rescaled_camera,
)
from fbtrack.calibrate.stage import calibrate_experiment, calibrate_folder
from fbtrack.calibrate.survey import (
    CORNER_ERROR,
    CornerErrorModel,
    ExtrinsicResult,
    calibrate_extrinsics,
    extrinsics_from_corners,
    extrinsics_from_image,
    extrinsics_from_images,
)

__all__ = [
    "CORNER_ERROR", "INTRINSIC_NAMES", "RIG_TOLERANCE", "CalibrationWarning", "CornerErrorModel",
    "ExtrinsicResult", "IntrinsicResult", "RigTolerance", "board_object_points",
    "calibrate_experiment", "calibrate_extrinsics", "calibrate_folder", "calibrate_intrinsics",
    "canonical_corner_order", "charuco_board", "extrinsics_from_corners", "extrinsics_from_image",
    "extrinsics_from_images", "find_board", "intrinsics_covariance", "object_points",
    "rescaled_camera",
]
