"""2D detection: per camera and frame, where the sample is in the image, and its combustion phase.

``detect_experiment(experiment)`` is the stage (:mod:`fbtrack.detect.stage`: inputs, the camera
order, the phase, ``results/detections.csv`` / ``.parquet``); :mod:`~fbtrack.detect.camera_pass`
runs one camera's video, :mod:`~fbtrack.detect.cross_view` combines the views (3D points,
occlusion). Inside a camera's pass: :mod:`~fbtrack.detect.tracker` (frame by frame),
:mod:`~fbtrack.detect.chunks` (resumable chunks), :mod:`~fbtrack.detect.params` (settings).
The table's columns: :mod:`fbtrack.detect.stage` and docs/formats.md.
"""

from fbtrack.detect.backends import (
    BACKENDS,
    Backend,
    Frame,
    KorniaBackend,
    OpenCVBackend,
    array_frames,
    make_backend,
    probe_video,
    video_frames,
)
from fbtrack.detect.background import RunningBackground
from fbtrack.detect.camera_pass import (
    background_window_start,
    detect_camera,
    refill_camera,
    undistort_rows,
)
from fbtrack.detect.cross_view import occlusion_pass as _occlusion_pass  # noqa: F401 (tests)
from fbtrack.detect.occlusion import VisibilityMap, occluded_points, visibility_map
from fbtrack.detect.params import DetectParams
from fbtrack.detect.stage import DETECTION_COLUMNS, detect_experiment
from fbtrack.detect.tracker import CameraTracker, TrackState
from fbtrack.geometry.views import camera_at_size, triangulate

__all__ = [
    "BACKENDS", "Backend", "CameraTracker", "DETECTION_COLUMNS", "DetectParams", "Frame",
    "KorniaBackend", "OpenCVBackend", "RunningBackground", "TrackState", "VisibilityMap",
    "array_frames", "background_window_start", "camera_at_size",
    "detect_camera", "detect_experiment", "make_backend", "occluded_points", "probe_video",
    "refill_camera",
    "triangulate", "undistort_rows", "video_frames", "visibility_map",
]
