"""The real KAIST / ECE276A calibration, embedded as constants, and the simulator's variant of it.

The numbers are copied from the course's ``param.zip`` (see
``../shared/data/ece276a_pr2_kaist/PROVENANCE.md``): encoder, lidar (LMS511), FOG and stereo
extrinsics, both camera YAMLs and the stereo baseline. The simulator writes them back through
``kaist.calib.write_calibration`` so that a simulated sequence is read exactly like a real one.

Only the stereo YAMLs can differ: by default the simulator renders *rectified* views, and then it
writes the calibration of what it rendered: identity rectification ``R``, zero distortion and
``K = P[:3, :3]`` (the ``P`` matrices, extrinsics and baseline stay the real ones). With
``raw_stereo`` the real YAMLs are written unchanged and the images are raw (distorted, unrectified).
"""

from __future__ import annotations

import numpy as np

from pfslam.types import (
    Calibration,
    CameraModel,
    EncoderModel,
    Extrinsic,
    LidarModel,
    StereoRig,
)

# --------------------------------------------------------------------------- EncoderParameter.txt
ENCODER_RESOLUTION = 4096.0
ENCODER_D_LEFT = 0.623479
ENCODER_D_RIGHT = 0.622806
ENCODER_WHEEL_BASE = 1.52439

# --------------------------------------------------------------------------- Vehicle2Lidar.txt (LMS511)
LIDAR_RPY_DEG = (142.759, 0.0584636, 89.9254)
LIDAR_R = np.array([
    [0.00130201, 0.796097, 0.605167],
    [0.999999, -0.000419027, -0.00160026],
    [-0.00102038, 0.605169, -0.796097],
])
LIDAR_T = np.array([0.8349, -0.0126869, 1.76416])

# --------------------------------------------------------------------------- lidar_param.txt
LIDAR_START_DEG = -5.0
LIDAR_END_DEG = 185.0
LIDAR_STEP_DEG = 0.666
LIDAR_N_BEAMS = 286
LIDAR_MAX_RANGE = 80.0

# --------------------------------------------------------------------------- Vehicle2FOG.txt
FOG_R = np.eye(3)
FOG_T = np.array([-0.335, -0.035, 0.78])

# --------------------------------------------------------------------------- Vehicle2Stereo.txt (left camera)
STEREO_RPY_DEG = (-90.878, 0.0132, -90.3899)
STEREO_R = np.array([
    [-0.00680499, -0.0153215, 0.99985],
    [-0.999977, 0.000334627, -0.00680066],
    [-0.000230383, -0.999883, -0.0153234],
])
STEREO_T = np.array([1.64239, 0.247401, 1.58411])

# --------------------------------------------------------------------------- stereo_param.txt
STEREO_BASELINE_MM = 475.143600050775

# --------------------------------------------------------------------------- left_camera.yaml / right_camera.yaml
IMAGE_WIDTH = 1280
IMAGE_HEIGHT = 560

LEFT_K = np.array([
    [8.1690378992770002e+02, 5.0510166700000003e-01, 6.0850726281690004e+02],
    [0.0, 8.1156803828490001e+02, 2.6347599764440002e+02],
    [0.0, 0.0, 1.0],
])
LEFT_D = np.array([-5.6143027800000002e-02, 1.3952563200000001e-01, -1.2155906999999999e-03,
                   -9.7281389999999998e-04, -8.0878168799999997e-02])
LEFT_R = np.array([
    [9.9996942080938533e-01, 3.6208456669806118e-04, -7.8119357978017733e-03],
    [-3.4412461339106772e-04, 9.9999729518344416e-01, 2.3002617343453663e-03],
    [7.8127475572218850e-03, -2.2975031148170580e-03, 9.9996684067775188e-01],
])
LEFT_P = np.array([
    [7.7537235550066748e+02, 0.0, 6.1947309112548828e+02, 0.0],
    [0.0, 7.7537235550066748e+02, 2.5718049049377441e+02, 0.0],
    [0.0, 0.0, 1.0, 0.0],
])

RIGHT_K = np.array([
    [8.1378205539589999e+02, 3.4880336220000002e-01, 6.1386419539320002e+02],
    [0.0, 8.0852165574269998e+02, 2.4941049348650000e+02],
    [0.0, 0.0, 1.0],
])
RIGHT_D = np.array([-5.4921981799999998e-02, 1.4243657430000001e-01, 7.5412299999999996e-05,
                    -6.7560530000000001e-04, -8.5665408299999996e-02])
RIGHT_R = np.array([
    [9.9998812489422739e-01, 2.4089155522231892e-03, -4.2364131513853301e-03],
    [-2.4186483057924992e-03, 9.9999444433315865e-01, -2.2937835970734117e-03],
    [4.2308640843048539e-03, 2.3040027516418276e-03, 9.9998839561287933e-01],
])
RIGHT_P = np.array([
    [7.7537235550066748e+02, 0.0, 6.1947309112548828e+02, -3.6841758740842312e+02],
    [0.0, 7.7537235550066748e+02, 2.5718049049377441e+02, 0.0],
    [0.0, 0.0, 1.0, 0.0],
])


def lidar_model() -> LidarModel:
    return LidarModel.from_fov(LIDAR_START_DEG, LIDAR_STEP_DEG, LIDAR_N_BEAMS, LIDAR_MAX_RANGE)


def encoder_model() -> EncoderModel:
    return EncoderModel(resolution=ENCODER_RESOLUTION, d_left=ENCODER_D_LEFT,
                        d_right=ENCODER_D_RIGHT, wheel_base=ENCODER_WHEEL_BASE)


def real_cameras() -> tuple[CameraModel, CameraModel]:
    """The two cameras exactly as in the real YAMLs (raw images: distortion + rectification)."""
    left = CameraModel(IMAGE_WIDTH, IMAGE_HEIGHT, LEFT_K.copy(), LEFT_D.copy(), LEFT_R.copy(),
                       LEFT_P.copy())
    right = CameraModel(IMAGE_WIDTH, IMAGE_HEIGHT, RIGHT_K.copy(), RIGHT_D.copy(), RIGHT_R.copy(),
                        RIGHT_P.copy())
    return left, right


def rectified_cameras() -> tuple[CameraModel, CameraModel]:
    """The calibration of already-rectified views: R = I, D = 0, K = P[:3, :3], the real P."""
    left = CameraModel(IMAGE_WIDTH, IMAGE_HEIGHT, LEFT_P[:, :3].copy(), np.zeros(5), np.eye(3),
                       LEFT_P.copy())
    right = CameraModel(IMAGE_WIDTH, IMAGE_HEIGHT, RIGHT_P[:, :3].copy(), np.zeros(5), np.eye(3),
                        RIGHT_P.copy())
    return left, right


def kaist_calibration(*, rectified: bool = False) -> Calibration:
    """The real KAIST calibration; ``rectified=True`` gives the YAMLs of rectified views."""
    left, right = rectified_cameras() if rectified else real_cameras()
    rig = StereoRig(
        left=left,
        right=right,
        baseline=STEREO_BASELINE_MM / 1000.0,
        vehicle_from_left=Extrinsic(STEREO_R.copy(), STEREO_T.copy()),
        bayer="BG",
        rectified=rectified,
    )
    return Calibration(
        vehicle_from_lidar=Extrinsic(LIDAR_R.copy(), LIDAR_T.copy()),
        lidar=lidar_model(),
        encoder=encoder_model(),
        vehicle_from_fog=Extrinsic(FOG_R.copy(), FOG_T.copy()),
        stereo=rig,
    )


def rectified_baseline() -> float:
    """Baseline implied by the right projection matrix: ``-P_right[0, 3] / f`` (m)."""
    return float(-RIGHT_P[0, 3] / RIGHT_P[0, 0])
