"""IMU half of the tracker: per-IMU orientation (an AHRS of :mod:`.methods`: VQF by default, or
imufusion), the arm chain, and its self-calibration from confident depth frames.  Frames and
units: :mod:`.frames`.

    tracks = track_recording(recording)                       # {segment: OrientationTrack}
    calib = calibrate_arm(tracks, labels, nominal_mountings(recording.metadata))
    arm = estimate_arm(tracks, calib, timestamps)            # camera frame, with confidences
"""

from .ahrs import AhrsConfig, OrientationTrack, estimate_orientations, track_orientations, track_recording
from .arm import ArmEstimate, estimate_arm
from .calibration import ArmCalibration, ArmPrior, CalibrationError, DepthLabels, calibrate_arm, calibrate_hand, nominal_mountings
from .frames import NWU_TO_CAMERA, earth_to_camera
from .hard_iron import HardIronFit, fit_hard_iron
from .methods import DEFAULT_METHOD, METHODS, AhrsBatch, make_ahrs

__all__ = [
    "AhrsBatch",
    "AhrsConfig",
    "ArmCalibration",
    "DEFAULT_METHOD",
    "METHODS",
    "make_ahrs",
    "ArmEstimate",
    "ArmPrior",
    "CalibrationError",
    "DepthLabels",
    "HardIronFit",
    "NWU_TO_CAMERA",
    "OrientationTrack",
    "calibrate_arm",
    "calibrate_hand",
    "earth_to_camera",
    "estimate_arm",
    "estimate_orientations",
    "fit_hard_iron",
    "nominal_mountings",
    "track_orientations",
    "track_recording",
]
