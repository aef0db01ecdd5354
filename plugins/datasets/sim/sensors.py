"""Sensor models of the simulator: wheel encoders, FOG, lidar; noise profiles.

Each term of a profile is a realistic value for a sensor class (the references are in the field
descriptions of ``NoiseTerms``):

* ``kaist``: a navigation-grade FOG (KVH DSP-1760 class, as on the KAIST vehicle), calibrated
  wheel encoders, the LMS511 lidar. Dead reckoning drifts about half a metre per km.
* ``degraded``: an automotive MEMS gyro, wheels with a 1 % diameter error and slip, a noisier
  lidar. Dead reckoning drifts metres per km: the filter has to fix the pose.
* ``consumer``: a consumer-grade robot or car kit: a MEMS gyro with a residual bias of tens of
  deg/h and a scale error of tenths of a percent, uncalibrated wheels (each wheel's scale off by up
  to 1.5 %, unequally), an effective wheel base off by up to 2 %, slip bursts (wheel spin or skid),
  and a lidar mounted up to 1 deg / 3 cm off its nominal pose. These systematic errors are drawn
  once per seed (``draw_consumer``); a filter has to estimate them, not average them out.
* ``none``: ideal sensors (only the encoder's quantization remains), for tests.

A term that a profile does not list is 0 (no error): the systematic terms ``wheel_base_error``,
``slip_burst_*`` and ``lidar_*_error`` are listed only by ``consumer`` (or by an override), so the
resolved terms, and with them the outputs, of ``kaist``, ``degraded`` and ``none`` do not carry
them.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numba import njit
from pydantic import Field

from pfslam.components import Params

NoiseProfile = Literal["kaist", "degraded", "consumer", "none"]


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
    wheel_base_error: float | None = Field(
        None, gt=-0.5, lt=0.5, description="relative error of the true effective wheel base (track) vs "
        "the calibration file (> 0: wider, dead reckoning over-turns on the encoders). 0 unless "
        "listed; consumer: drawn per seed in +-0.02 (pneumatic tyres: the contact patches, not the "
        "measured wheel centres, set the turning geometry; 1-3 %)")
    slip_burst_rate_per_min: float | None = Field(
        None, ge=0, description="mean number of slip bursts per minute (a Poisson process; each burst "
        "hits one wheel). 0 unless listed; consumer: drawn per seed in 0.5-2")
    slip_burst_duration_s: float | None = Field(
        None, gt=0, description="length of a slip burst (s; a raised-cosine profile). consumer 1.0")
    slip_burst_magnitude: float | None = Field(
        None, ge=0, lt=1, description="peak relative slip of a burst (each burst draws its peak "
        "uniformly in 0.3-1 x this, with a random sign: spin > 0, skid < 0). consumer 0.1 (wheel spin "
        "on pulling away, skid on braking on wet or loose ground: 5-20 %)")
    lidar_yaw_error_deg: float | None = Field(
        None, description="yaw of the true lidar mounting vs the calibration file (deg, about the "
        "vehicle's z axis). 0 unless listed; consumer: drawn per seed in +-1 (a bracket fitted by eye)")
    lidar_x_error_m: float | None = Field(
        None, description="forward offset of the true lidar mounting vs the calibration file (m). 0 "
        "unless listed; consumer: drawn per seed in +-0.03")
    lidar_y_error_m: float | None = Field(
        None, description="leftward offset of the true lidar mounting vs the calibration file (m). 0 "
        "unless listed; consumer: drawn per seed in +-0.03")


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
    # the white-noise terms of the consumer kit; its systematic terms are drawn per seed
    "consumer": dict(fog_arw_deg_rt_h=0.5, fog_tilt_arw_deg_rt_h=0.5, wheel_slip_sigma=0.005,
                     wheel_slip_tau_s=0.5, lidar_range_sigma_m=0.03, lidar_dropout=0.01,
                     stamp_jitter_us=20.0, image_noise_dn=3.0, slip_burst_duration_s=1.0,
                     slip_burst_magnitude=0.1),
    "none": dict(fog_bias_deg_h=0.0, fog_arw_deg_rt_h=0.0, fog_scale_ppm=0.0,
                 fog_tilt_arw_deg_rt_h=0.0, wheel_diameter_error=0.0, wheel_diameter_asymmetry=0.0,
                 wheel_slip_sigma=0.0, wheel_slip_tau_s=0.5, lidar_range_sigma_m=0.0,
                 lidar_dropout=0.0, stamp_jitter_us=0.0, image_noise_dn=0.0),
}


# the seed stream of the consumer profile's draws (the generator's streams are 1-9)
CONSUMER_STREAM = 20


def draw_consumer(seed: int) -> dict[str, float]:
    """The systematic errors of one consumer-grade kit, drawn from ``seed`` (uniform in the
    documented ranges of ``NoiseTerms``): per-wheel scale errors in +-1.5 % each (so their mean is
    ``wheel_diameter_error`` and their difference ``wheel_diameter_asymmetry``), a gyro bias of
    10-60 deg/h of either sign, a gyro scale error in +-5000 ppm, the wheel-base error, the slip
    burst rate and the lidar mounting error."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x51A, CONSUMER_STREAM]))
    left, right = rng.uniform(-0.015, 0.015, 2)
    bias = rng.uniform(10.0, 60.0) * (1.0 if rng.random() < 0.5 else -1.0)
    return dict(
        wheel_diameter_error=float(0.5 * (left + right)),
        wheel_diameter_asymmetry=float(right - left),
        fog_bias_deg_h=float(bias),
        fog_scale_ppm=float(rng.uniform(-5000.0, 5000.0)),
        wheel_base_error=float(rng.uniform(-0.02, 0.02)),
        slip_burst_rate_per_min=float(rng.uniform(0.5, 2.0)),
        lidar_yaw_error_deg=float(rng.uniform(-1.0, 1.0)),
        lidar_x_error_m=float(rng.uniform(-0.03, 0.03)),
        lidar_y_error_m=float(rng.uniform(-0.03, 0.03)),
    )


def resolve_noise(profile: str, overrides: NoiseTerms, seed: int = 0) -> dict[str, float]:
    """The profile's terms (for ``consumer``: with the systematic errors drawn from ``seed``) with
    the non-``None`` overrides applied. Terms the result does not list are 0 (``term``)."""
    out = dict(PROFILES[profile])
    if profile == "consumer":
        out.update(draw_consumer(seed))
    for k, v in overrides.model_dump().items():
        if v is not None:
            out[k] = float(v)
    return out


def term(noise: dict, name: str) -> float:
    """A resolved noise term; 0.0 where the profile does not list it (no such error)."""
    return float(noise.get(name, 0.0))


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
                  calib_enc, rng: np.random.Generator, start_counts: tuple[int, int],
                  burst_rng: np.random.Generator | None = None) -> np.ndarray:
    """Cumulative int64 counts (N, 2) of the wheels travelling ``left_m`` / ``right_m`` (m).

    True diameters differ from the calibration by ``wheel_diameter_error`` (+- half the
    asymmetry); each wheel slips by a Gauss-Markov relative error, plus the slip bursts of
    ``slip_bursts`` (drawn from ``burst_rng``, only when the profile has a burst rate); counts are
    floored.
    """
    bursts = None
    if term(noise, "slip_burst_rate_per_min") > 0:
        if burst_rng is None:
            raise ValueError("slip bursts need their own random stream (burst_rng)")
        bursts = slip_bursts(times_s, noise, burst_rng)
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
        if bursts is not None:
            inc = inc * (1.0 + bursts[:, w])
        rot = np.cumsum(inc)  # distance rolled on the wheel circumference
        tick = np.pi * d / calib_enc.resolution
        out[:, w] = np.floor(rot / tick).astype(np.int64) + int(start_counts[w])
    return out


def slip_bursts(times_s: np.ndarray, noise: dict, rng: np.random.Generator) -> np.ndarray:
    """(N, 2) relative slip of the left / right wheel from bursts: a Poisson process of
    ``slip_burst_rate_per_min``; each burst hits one wheel with a raised-cosine profile of
    ``slip_burst_duration_s`` and a peak of +-(0.3-1) x ``slip_burst_magnitude``."""
    out = np.zeros((len(times_s), 2))
    if len(times_s) == 0:
        return out
    t0, t1 = float(times_s[0]), float(times_s[-1])
    rate = term(noise, "slip_burst_rate_per_min") / 60.0
    n = int(rng.poisson(rate * max(t1 - t0, 0.0)))
    starts = np.sort(rng.uniform(t0, t1, n))
    wheels = rng.integers(0, 2, n)
    peaks = rng.uniform(0.3, 1.0, n) * term(noise, "slip_burst_magnitude") * np.where(
        rng.random(n) < 0.5, 1.0, -1.0)
    dur = term(noise, "slip_burst_duration_s") or 1.0
    for s0, w, a in zip(starts, wheels, peaks):
        lo, hi = np.searchsorted(times_s, [s0, s0 + dur])
        phase = (times_s[lo:hi] - s0) / dur
        out[lo:hi, w] += a * 0.5 * (1.0 - np.cos(2.0 * np.pi * phase))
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
    dyaw = (heading_now - heading_prev) * (1.0 + 1e-6 * term(noise, "fog_scale_ppm"))
    dyaw = dyaw + np.deg2rad(term(noise, "fog_bias_deg_h")) / 3600.0 * dt_s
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


def true_lidar_mount(nominal, noise: dict):
    """The lidar's true extrinsic: the nominal (calibration-file) one moved by the mounting error
    (``lidar_yaw_error_deg`` about the vehicle's z axis, then ``lidar_x_error_m`` /
    ``lidar_y_error_m`` in the vehicle frame); the nominal object itself when there is none."""
    yaw = np.deg2rad(term(noise, "lidar_yaw_error_deg"))
    dx, dy = term(noise, "lidar_x_error_m"), term(noise, "lidar_y_error_m")
    if yaw == 0.0 and dx == 0.0 and dy == 0.0:
        return nominal
    c, s_ = np.cos(yaw), np.sin(yaw)
    Rz = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
    R = Rz @ np.asarray(nominal.R, dtype=np.float64)
    T = Rz @ np.asarray(nominal.T, dtype=np.float64).reshape(3) + np.array([dx, dy, 0.0])
    return type(nominal)(R, T.reshape(np.shape(nominal.T)))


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
