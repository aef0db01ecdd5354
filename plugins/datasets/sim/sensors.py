"""Sensor models of the simulator: wheel encoders, FOG, lidar; noise profiles.

Each term of a profile is a realistic value for a sensor class (the references are in the field
descriptions of ``NoiseTerms``):

* ``kaist``: a navigation-grade FOG (KVH DSP-1760 class, as on the KAIST vehicle), calibrated
  wheel encoders, the LMS511 lidar. Dead reckoning drifts about half a metre per km.
* ``degraded``: an automotive MEMS gyro, wheels with a 1 % diameter error and slip, a noisier
  lidar. Dead reckoning drifts metres per km: the filter has to fix the pose.
* ``none``: ideal sensors (only the encoder's quantization remains), for tests.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numba import njit
from pydantic import Field

from pfslam.components import Params

NoiseProfile = Literal["kaist", "degraded", "none"]


class NoiseTerms(Params):
    """Individual noise terms; ``None`` takes the value of the selected profile."""

    fog_bias_deg_h: float | None = Field(
        None, description="constant yaw-rate bias of the gyro (deg/h). kaist 1.0 (turn-on residual of "
        "a navigation-grade FOG, KVH DSP-1760 class: bias instability <= 0.05 deg/h); degraded 30 "
        "(automotive MEMS gyro, 10-100 deg/h residual)")
    fog_arw_deg_rt_h: float | None = Field(
        None, ge=0, description="angle random walk of the yaw increments (deg/sqrt(h)). kaist 0.012 "
        "(DSP-1760 datasheet); degraded 0.5 (automotive MEMS, 0.3-1 deg/sqrt(h))")
    fog_scale_ppm: float | None = Field(
        None, description="scale-factor error of the yaw increments (ppm). kaist 50 (FOG <= 50 ppm); "
        "degraded 3000 (MEMS 0.1-0.5 %)")
    fog_tilt_arw_deg_rt_h: float | None = Field(
        None, ge=0, description="angle random walk of the roll / pitch increments (deg/sqrt(h)); the "
        "true roll and pitch are 0 (flat world). kaist 0.012; degraded 0.5")
    wheel_diameter_error: float | None = Field(
        None, description="relative error of the true wheel diameters vs the calibration file (both "
        "wheels; > 0: wheels larger, dead reckoning too short). kaist 0.0005 (calibrated, tyre "
        "pressure / load variation); degraded 0.01 (uncalibrated tyres, 1 %)")
    wheel_diameter_asymmetry: float | None = Field(
        None, description="relative right-minus-left diameter error on top of wheel_diameter_error. "
        "kaist 0.0002; degraded 0.003")
    wheel_slip_sigma: float | None = Field(
        None, ge=0, description="std of the relative longitudinal slip of each wheel per encoder sample "
        "(a Gauss-Markov process of correlation time wheel_slip_tau_s). kaist 0.001 (dry asphalt, "
        "gentle driving); degraded 0.01 (1 %: wet road, worn tyres)")
    wheel_slip_tau_s: float | None = Field(
        None, gt=0, description="correlation time of the slip process (s). 0.5 in every profile")
    lidar_range_sigma_m: float | None = Field(
        None, ge=0, description="std of the lidar range noise (m). kaist 0.02 (SICK LMS511: "
        "statistical 6-12 mm plus systematic +-25 mm); degraded 0.03")
    lidar_dropout: float | None = Field(
        None, ge=0, le=1, description="probability that a return is lost (written as 0.0). kaist 0.002; "
        "degraded 0.01 (dark / wet surfaces)")
    stamp_jitter_us: float | None = Field(
        None, ge=0, description="std of the sampling-time jitter of every stream (us); stamps stay "
        "exact, the samples are taken at the jittered times. 20 in every profile")
    image_noise_dn: float | None = Field(
        None, ge=0, description="std of the camera's read + shot noise (grey levels of 255). kaist 1.5 "
        "(Pointgrey Flea3 class in daylight); degraded 3.0")


PROFILES: dict[str, dict[str, float]] = {
    "kaist": dict(fog_bias_deg_h=1.0, fog_arw_deg_rt_h=0.012, fog_scale_ppm=50.0,
                  fog_tilt_arw_deg_rt_h=0.012, wheel_diameter_error=0.0005,
                  wheel_diameter_asymmetry=0.0002, wheel_slip_sigma=0.001, wheel_slip_tau_s=0.5,
                  lidar_range_sigma_m=0.02, lidar_dropout=0.002, stamp_jitter_us=20.0,
                  image_noise_dn=1.5),
    "degraded": dict(fog_bias_deg_h=30.0, fog_arw_deg_rt_h=0.5, fog_scale_ppm=3000.0,
                     fog_tilt_arw_deg_rt_h=0.5, wheel_diameter_error=0.01,
                     wheel_diameter_asymmetry=0.003, wheel_slip_sigma=0.01, wheel_slip_tau_s=0.5,
                     lidar_range_sigma_m=0.03, lidar_dropout=0.01, stamp_jitter_us=20.0,
                     image_noise_dn=3.0),
    "none": dict(fog_bias_deg_h=0.0, fog_arw_deg_rt_h=0.0, fog_scale_ppm=0.0,
                 fog_tilt_arw_deg_rt_h=0.0, wheel_diameter_error=0.0, wheel_diameter_asymmetry=0.0,
                 wheel_slip_sigma=0.0, wheel_slip_tau_s=0.5, lidar_range_sigma_m=0.0,
                 lidar_dropout=0.0, stamp_jitter_us=0.0, image_noise_dn=0.0),
}


def resolve_noise(profile: str, overrides: NoiseTerms) -> dict[str, float]:
    """The profile's terms with the non-``None`` overrides applied."""
    out = dict(PROFILES[profile])
    for k, v in overrides.model_dump().items():
        if v is not None:
            out[k] = float(v)
    return out


# --------------------------------------------------------------------------- sampling times


def stamps(t0_ns: int, offset_ns: int, period_ns: int, count: int, jitter_us: float,
           rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``count`` int64 stamps ``t0 + offset + k*period + jitter`` and their times in seconds
    relative to ``t0`` (float64). Jitter is clipped to a quarter period (stamps stay increasing)."""
    k = np.arange(count, dtype=np.int64)
    t = t0_ns + offset_ns + k * period_ns
    if jitter_us > 0:
        j = rng.normal(0.0, jitter_us * 1e3, count)
        j = np.clip(j, -period_ns / 4, period_ns / 4)
        t = t + np.round(j).astype(np.int64)
    return t.astype(np.int64), (t - t0_ns).astype(np.float64) / 1e9


# --------------------------------------------------------------------------- encoders


def encoder_ticks(left_m: np.ndarray, right_m: np.ndarray, times_s: np.ndarray, noise: dict,
                  calib_enc, rng: np.random.Generator, start_counts: tuple[int, int]) -> np.ndarray:
    """Cumulative int64 counts (N, 2) of the wheels travelling ``left_m`` / ``right_m`` (m).

    True diameters differ from the calibration by ``wheel_diameter_error`` (+- half the
    asymmetry); each wheel slips by a Gauss-Markov relative error; counts are floored.
    """
    err = noise["wheel_diameter_error"]
    asym = noise["wheel_diameter_asymmetry"]
    d_true = (calib_enc.d_left * (1.0 + err - 0.5 * asym), calib_enc.d_right * (1.0 + err + 0.5 * asym))
    out = np.empty((len(times_s), 2), dtype=np.int64)
    sigma = noise["wheel_slip_sigma"]
    tau = noise["wheel_slip_tau_s"]
    dt = np.diff(times_s, prepend=times_s[0])
    for w, (travel, d) in enumerate(zip((left_m, right_m), d_true)):
        inc = np.diff(travel, prepend=travel[0])
        if sigma > 0:
            rho = np.exp(-np.maximum(dt, 0.0) / tau)
            white = rng.normal(0.0, 1.0, len(inc))
            drive = np.sqrt(np.maximum(1.0 - rho * rho, 0.0)) * sigma * white
            slip = _gauss_markov(rho, drive, float(sigma * white[0]))
            inc = inc * (1.0 + slip)
        rot = np.cumsum(inc)  # distance rolled on the wheel circumference
        tick = np.pi * d / calib_enc.resolution
        out[:, w] = np.floor(rot / tick).astype(np.int64) + int(start_counts[w])
    return out


@njit(cache=True)
def _gauss_markov(rho: np.ndarray, drive: np.ndarray, e0: float) -> np.ndarray:
    """First-order Gauss-Markov sequence: ``e[0] = e0``, ``e[k] = rho[k] e[k-1] + drive[k]``."""
    out = np.empty_like(drive)
    e = e0
    for k in range(drive.shape[0]):
        if k > 0:
            e = rho[k] * e + drive[k]
        out[k] = e
    return out


# --------------------------------------------------------------------------- FOG


def fog_deltas(heading_now: np.ndarray, heading_prev: np.ndarray, dt_s: np.ndarray, noise: dict,
               rng: np.random.Generator) -> np.ndarray:
    """(N, 3) increments (d_roll, d_pitch, d_yaw) rad per sample of a gyro on a level vehicle."""
    n = heading_now.shape[0]
    dyaw = (heading_now - heading_prev) * (1.0 + 1e-6 * noise["fog_scale_ppm"])
    dyaw = dyaw + np.deg2rad(noise["fog_bias_deg_h"]) / 3600.0 * dt_s
    arw = np.deg2rad(noise["fog_arw_deg_rt_h"]) / 60.0  # rad / sqrt(s)
    if arw > 0:
        dyaw = dyaw + arw * np.sqrt(dt_s) * rng.normal(0.0, 1.0, n)
    out = np.zeros((n, 3))
    tilt = np.deg2rad(noise["fog_tilt_arw_deg_rt_h"]) / 60.0
    if tilt > 0:
        out[:, :2] = tilt * np.sqrt(dt_s)[:, None] * rng.normal(0.0, 1.0, (n, 2))
    out[:, 2] = dyaw
    return out


# --------------------------------------------------------------------------- lidar


def lidar_measure(true_ranges: np.ndarray, noise: dict, max_range: float,
                  rng: np.random.Generator) -> np.ndarray:
    """Noisy float32 ranges: Gaussian noise, dropouts; no hit or beyond ``max_range`` -> 0.0."""
    r = true_ranges.astype(np.float64)
    hit = np.isfinite(r) & (r <= max_range)
    sigma = noise["lidar_range_sigma_m"]
    if sigma > 0:
        r = r + sigma * rng.standard_normal(r.shape)
    p = noise["lidar_dropout"]
    if p > 0:
        hit &= rng.random(r.shape) >= p
    hit &= (r > 0) & (r <= max_range)
    out = np.where(hit, r, 0.0).astype(np.float32)
    return out
