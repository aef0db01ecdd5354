"""``diffdrive-fog``: differential drive from wheel encoders, yaw from the fiber-optic gyro.

Controls are precomputed once in :meth:`DiffDriveFog.bind` for every filter step; :meth:`predict`
only adds noise and integrates, vectorized over particles.

Distance. Each wheel's cumulative distance is ``ticks / resolution * pi * d``; linear
interpolation of that cumulative signal at the filter times is the exact integral of the
piecewise-constant wheel speed ``v = dticks / resolution * pi * d / dt`` between encoder samples,
so nothing is lost when several encoder samples fall into one filter step (or one encoder
interval spans several steps). The vehicle's distance is the mean of the two wheels.

Yaw. The FOG rows are yaw *increments* (rad per sample, ~1 kHz), not rates: their cumulative sum,
interpolated at the filter times, is the yaw turned in each step. The FOG's increments are rotated
into the vehicle frame with its extrinsic (``vehicle_from_fog``, the identity for KAIST): the
vehicle yaw increment is ``(R_vf @ [d_roll, d_pitch, d_yaw])[2]``, so a gyro mounted upside down
(``R = diag(1, -1, -1)``) turns the right way. Without a FOG (or with ``use_fog: false``) the yaw
comes from the wheels: ``(d_right - d_left) / wheel_base``.

Integration. Within a step the vehicle is taken to move on a circular arc (constant speed and
yaw rate): ``x += ds * sinc(dyaw/2) * cos(yaw + dyaw/2)`` (and ``sin`` for y), which is exact for
an arc and equals midpoint integration to second order.

Noise. Per particle and step, zero-mean Gaussian on distance and yaw increment::

    std(ds)   = sqrt(sigma_v**2 * dt + alpha_v**2 * |ds|)
    std(dyaw) = sqrt(sigma_w**2 * dt + alpha_w**2 * |ds|)

``sigma_v`` / ``sigma_w`` are white noise on the speed / yaw rate (m/s/sqrt(Hz) = m/sqrt(s),
rad/sqrt(s)), integrated over the step: the noise on ``v`` scaled by ``dt`` as a random walk, i.e.
``sqrt(dt)`` rather than ``dt``. That choice makes the spread of the particle cloud after a
given *time* independent of the filter rate (scan rate, ``update_every``, ``max_scans``):
with ``std = sigma*dt`` a 100 Hz lidar would diffuse the cloud ten times less per second than a
10 Hz one, and a config tuned on one data set would not carry over. ``alpha_v`` / ``alpha_w`` are
the same idea per metre driven (wheel slip, tyre deformation): after ``L`` metres the distance
error has std ``alpha_v * sqrt(L)``, again independent of the step size. All four zero: exact,
deterministic dead reckoning (and no random numbers are drawn).

Defaults: ``sigma_v = 0.001 m/sqrt(s)``, ``sigma_w = 1e-5 rad/sqrt(s)``, ``alpha_v = alpha_w = 0``
(``{sigma_v: 0, sigma_w: 0}`` is dead reckoning), matched to KAIST-class sensors: the FOG's
angle random walk (about 3.5e-6 rad/sqrt(s)) and bias (about 1 deg/h) and 4096-tick encoders
with 0.1 % slip drift less than that between lidar corrections. Larger values let the particles
wander in directions the lidar cannot observe at the map's resolution (yaw below about 0.5 deg,
position below a cell), and the map, built from the best particle, follows them. For a MEMS
gyro / slipping wheels (the sim's ``degraded`` profile, FOG-less rovers) raise ``sigma_w`` to
~0.01-0.02 and use ``alpha_v`` / ``alpha_w``.

Calibration per particle. White noise cannot stand for a wheel diameter that is 1 % off or a
gyro bias of 30 deg/h: those errors are constant, and their effect grows with distance and time
rather than with its square root. With ``scale_sigma`` / ``gyro_bias_sigma`` every particle
carries its own distance scale ``s ~ N(1, scale_sigma)`` and yaw-rate bias
``b ~ N(0, gyro_bias_sigma)`` (drawn at its first step, then random walks of ``scale_walk`` per
sqrt(m) and ``gyro_bias_walk`` per sqrt(s)); it drives ``s * ds`` and turns ``dyaw - b * dt``.
Resampling keeps the particles, hence the calibrations, that agree with the map (the runner calls
:meth:`DiffDriveFog.resampled`). All zero (the default): no extra random numbers are drawn.

Calibration from the matcher's corrections. Selection is a weak way to learn a calibration when
the map is built from the particles' own (mean) pose: that map agrees with the mean's calibration,
and in the stretches where the scan cannot see along the road the weights let the scales drift.
With ``scale_adapt_distance`` / ``bias_adapt_time`` each particle's calibration also integrates
its own corrections (the runner calls :meth:`DiffDriveFog.corrected` with the poses before and
after the observation model moved them): a scale too small by ``e`` leaves the predicted pose
``e * D`` behind after ``D`` metres, the matcher pulls it forward by about that, and the scale
gains ``e * D / scale_adapt_distance``, so the error decays over ``scale_adapt_distance`` metres
driven; likewise a bias error decays over ``bias_adapt_time`` seconds. The scan matcher is the
proportional term of the correction, this the integral one; as in any PI loop, an offset the
matcher recovers at once (after a stretch it could not correct) also moves the calibration, by
offset / scale_adapt_distance, so the distance should be longer than such stretches. Either can
be used with ``scale_sigma = gyro_bias_sigma = 0`` (all particles start at 1 and 0).

The same corrections can teach two more terms. ``gyro_scale_adapt_angle``: a gyro that reads
``1 + g`` times the true turn leaves ``g * A`` of yaw error after turning ``A`` rad; the turn's
share of a yaw correction (next to the bias's ``b * t``) moves each particle's ``g``, which then
turns ``dyaw / (1 + g)``. ``crab_adapt_distance``: a lidar mounted ``d`` off its calibrated yaw
sees the world turned by ``-d``, so in the frame of the map the vehicle travels at an angle to
the heading the scans fix; the corrections across the heading, per metre driven, teach each
particle that crab angle, and it drives along heading + crab. The corrections are gated
(``adapt_gate_m`` / ``adapt_gate_deg``: a snap back after a stretch the matcher could not
correct, or a wrong match, is no calibration error), the estimates bounded (``scale_max_error``,
``gyro_bias_max``, ``gyro_scale_max_error``, ``crab_max_deg``), and with
``adapt_degenerate_ratio`` the scale learns nothing while the particle cloud is that many times
longer along the heading than across it (a straight street, a corridor: there the along-track
corrections follow the map's drift, not the wheels). ``alpha_turn`` is yaw noise per radian
turned, ``std = alpha_turn * sqrt(|dyaw|)``, for a gyro's scale error. All of these are off by
default, and then draw no random numbers and change nothing.

Outside the encoder's time span there is no motion and no noise.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from pydantic import Field

from pfslam.components import Component, Params
from pfslam.errors import DataError
from pfslam.se2 import relative_poses, wrap_angle
from pfslam.types import NS_PER_S, Sequence

# --------------------------------------------------------------------------- shared helpers


def source_of(sequence: Sequence, stream: str) -> str:
    """What a ``DataError`` about ``stream`` names: the data set's path (or name) and the stream."""
    where = str(sequence.source) if sequence.source is not None else sequence.name
    return f"{where} [{stream}]"


def usable_samples(t: np.ndarray, sequence: Sequence, stream: str) -> np.ndarray:
    """Indices of the samples to interpolate: of a run of equal time stamps, the last one.

    Time stamps that go backwards are an error naming the stream and the sample.
    """
    t = np.asarray(t, dtype=np.int64)
    if t.shape[0] == 0:
        raise DataError(source_of(sequence, stream), "the stream has no samples")
    d = np.diff(t)
    if np.any(d < 0):
        bad = int(np.argmax(d < 0)) + 1
        raise DataError(source_of(sequence, stream),
                        f"time stamps go backwards at sample {bad} "
                        f"({int(t[bad - 1])} ns -> {int(t[bad])} ns)")
    keep = np.ones(t.shape[0], dtype=bool)
    keep[:-1] = d > 0
    return np.flatnonzero(keep)


def interp_ns(times: np.ndarray, t: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Linear interpolation of ``values(t)`` at ``times`` (int64 ns), clamped at both ends.

    Times are shifted to ``t[0]`` before the conversion to float, so nanoseconds survive on
    long logs with epoch time stamps.
    """
    t = np.asarray(t, dtype=np.int64)
    q = (np.asarray(times, dtype=np.int64) - t[0]).astype(np.float64)
    return np.interp(q, (t - t[0]).astype(np.float64), values)


def increments(cum: np.ndarray) -> np.ndarray:
    """Per-step increments of a cumulative signal sampled at the filter times; step 0 is zero."""
    out = np.zeros_like(cum)
    out[1:] = np.diff(cum)
    return out


def fog_yaw_increments(sequence: Sequence, times: np.ndarray) -> np.ndarray:
    """The vehicle's yaw turned in each step between consecutive ``times`` (int64 ns), from the
    FOG (or gyro) increments of ``sequence.fog`` rotated into the vehicle frame; step 0 is zero."""
    clipped = np.asarray(times, dtype=np.int64)
    fog = sequence.fog
    delta = np.asarray(fog.delta, dtype=np.float64)
    t_all = np.asarray(fog.t, dtype=np.int64)
    if delta.ndim != 2 or delta.shape[1] != 3 or delta.shape[0] != t_all.shape[0]:
        raise DataError(source_of(sequence, "fog"),
                        f"FOG rows must be (N, 3) increments (d_roll, d_pitch, d_yaw) for "
                        f"N={t_all.shape[0]} time stamps, got shape {delta.shape}")
    if not np.all(np.isfinite(delta)):
        bad = int(np.argmax(~np.all(np.isfinite(delta), axis=1)))
        raise DataError(source_of(sequence, "fog"), f"non-finite increment at sample {bad}")
    ext = sequence.calibration.vehicle_from_fog
    r_z = np.asarray(ext.R, dtype=np.float64)[2] if ext is not None else np.array([0.0, 0.0, 1.0])
    # Rotation increments are vectors of the FOG frame: the vehicle's yaw is the z component
    # of R_vf @ delta.
    cum = np.cumsum(delta @ r_z)
    keep = usable_samples(t_all, sequence, "fog")
    t_fog, cum = t_all[keep], cum[keep]  # equal stamps: the cumulative sum keeps every sample
    # Row i is the increment over (t[i-1], t[i]]; the first row covers one period before t[0].
    period = int(t_fog[1] - t_fog[0]) if t_fog.shape[0] > 1 else 1
    t_fog = np.concatenate([[t_fog[0] - period], t_fog])
    cum = np.concatenate([[0.0], cum])
    return increments(interp_ns(clipped, t_fog, cum))


# --------------------------------------------------------------------------- the model


class DiffDriveFog(Component):
    """Differential drive: encoder distance, FOG yaw (wheel yaw without a FOG), arc integration."""

    name: ClassVar[str] = "diffdrive-fog"
    summary: ClassVar[str] = "differential drive: wheel encoders for distance, FOG (or wheels) for yaw"

    class Params(Params):
        sigma_v: float = Field(
            0.001, ge=0.0,
            description="white noise on the speed, m/sqrt(s): a step of dt seconds gets distance "
                        "noise with std sigma_v*sqrt(dt) (random walk, independent of the filter rate)",
        )
        sigma_w: float = Field(
            1e-5, ge=0.0,
            description="white noise on the yaw rate, rad/sqrt(s): yaw noise std sigma_w*sqrt(dt) per step",
        )
        alpha_v: float = Field(
            0.0, ge=0.0,
            description="distance noise per metre driven, sqrt(m): std alpha_v*sqrt(|ds|) per step "
                        "(wheel slip; alpha_v*sqrt(L) after L metres)",
        )
        alpha_w: float = Field(
            0.0, ge=0.0,
            description="yaw noise per metre driven, rad/sqrt(m): std alpha_w*sqrt(|ds|) per step "
                        "(raise it when the yaw comes from the wheels)",
        )
        use_fog: bool = Field(
            True,
            description="yaw from the FOG when the data set has one; false (or no FOG): from the "
                        "wheel distance difference over the wheel base",
        )
        scale_sigma: float = Field(
            0.0, ge=0.0, le=0.5,
            description="per-particle calibration: each particle drives ds * s with its own scale "
                        "s ~ N(1, scale_sigma) drawn at the first step (0.01: wheel diameters "
                        "known to 1 %); resampling keeps the scales that match the map",
        )
        scale_walk: float = Field(
            0.0, ge=0.0,
            description="random walk of each particle's scale per sqrt(m) driven (lets the "
                        "population keep exploring scales; 0: fixed after the first step)",
        )
        gyro_bias_sigma: float = Field(
            0.0, ge=0.0,
            description="per-particle calibration: each particle subtracts its own yaw-rate bias "
                        "b ~ N(0, gyro_bias_sigma) rad/s (1.5e-4: a MEMS gyro's 30 deg/h)",
        )
        gyro_bias_walk: float = Field(
            0.0, ge=0.0, description="random walk of each particle's bias, rad/s per sqrt(s)",
        )
        scale_adapt_distance: float = Field(
            0.0, ge=0.0,
            description="learn each particle's scale from the scan matcher's corrections: a "
                        "correction of c metres along the heading after driving D metres moves "
                        "the scale by c/scale_adapt_distance (sign of D), so a scale error decays "
                        "over about this many metres (0: off; with scale_sigma = 0 every particle "
                        "starts at 1)",
        )
        bias_adapt_time: float = Field(
            0.0, ge=0.0,
            description="learn each particle's gyro bias from the matcher's yaw corrections: a "
                        "correction of c rad moves the bias by -c/bias_adapt_time, so a bias error "
                        "decays over about this many seconds (0: off; with gyro_bias_sigma = 0 every "
                        "particle starts at 0)",
        )
        alpha_turn: float = Field(
            0.0, ge=0.0,
            description="yaw noise per radian turned, sqrt(rad): std alpha_turn*sqrt(|dyaw|) per "
                        "step (a gyro's scale error shows in the turns, not on the straights)",
        )
        gyro_scale_adapt_angle: float = Field(
            0.0, ge=0.0,
            description="learn each particle's gyro scale factor from the matcher's yaw "
                        "corrections while turning: a correction of c rad after turning A rad moves "
                        "the factor by -c*sign(A)*w/gyro_scale_adapt_angle, w = the share of the "
                        "step's expected yaw error the turn explains; an error decays over about "
                        "this many radians turned (0: off)",
        )
        crab_adapt_distance: float = Field(
            0.0, ge=0.0,
            description="learn each particle's crab angle (the direction of travel minus the "
                        "heading the scans fix: a lidar mounted off its calibrated yaw) from the "
                        "matcher's corrections across the heading: a correction of c metres across "
                        "after driving D metres moves the angle by c/crab_adapt_distance rad (sign "
                        "of D); the error decays over about this many metres (0: off)",
        )
        crab_max_deg: float = Field(
            0.0, ge=0.0, le=10.0,
            description="bound of the learned crab angle, deg (0: unbounded)",
        )
        adapt_gate_m: float = Field(
            0.0, ge=0.0,
            description="learn only from corrections shorter than this (m, along the heading): a "
                        "longer jump (the matcher snapping back after a stretch it could not "
                        "correct, a wrong match) is not a calibration error (0: no gate)",
        )
        adapt_gate_deg: float = Field(
            0.0, ge=0.0,
            description="learn the gyro terms only from yaw corrections smaller than this (deg; "
                        "0: no gate)",
        )
        adapt_degenerate_ratio: float = Field(
            0.0, ge=0.0,
            description="no scale learning while the particle cloud is at least this many times "
                        "longer along the heading than across it (a straight street, a corridor: "
                        "the scans do not fix the position along it, and the corrections there are "
                        "the map's drift, not the wheels'); 0: always learn",
        )
        scale_max_error: float = Field(
            0.0, ge=0.0, le=0.5,
            description="bound of the learned wheel scale: |scale - 1| <= this (0: unbounded)",
        )
        gyro_bias_max: float = Field(
            0.0, ge=0.0,
            description="bound of the learned gyro bias, rad/s (0: unbounded; 1e-3 = 206 deg/h)",
        )
        gyro_scale_max_error: float = Field(
            0.0, ge=0.0, le=0.5,
            description="bound of the learned gyro scale error (0: unbounded; 0.02 = 2 %)",
        )

    def __init__(self, params: "DiffDriveFog.Params", *, rng: np.random.Generator):
        super().__init__(params, rng=rng)
        self.ds = np.zeros(0)  # (M,) distance of step k (m), ds[0] = 0
        self.dyaw = np.zeros(0)  # (M,) yaw increment of step k (rad)
        self.dt = np.zeros(0)  # (M,) seconds of step k inside the encoder's span
        self.yaw_source = ""  # "fog" or "wheels" after bind
        self._sd_ds = np.zeros(0)
        self._sd_dyaw = np.zeros(0)
        self._work = np.zeros((4, 0))
        self.scale = np.zeros(0)  # (N,) per-particle distance scale (with scale_sigma/walk)
        self.bias = np.zeros(0)  # (N,) per-particle yaw-rate bias, rad/s (with gyro_bias_*)
        self.gscale = np.zeros(0)  # (N,) per-particle gyro scale error (turns dyaw / (1 + g))
        self.crab = np.zeros(0)  # (N,) per-particle crab angle: travel direction - heading (rad)
        self._driven = 0.0  # nominal metres driven since the last correction
        self._turned = 0.0  # nominal yaw turned since the last correction (rad)
        self._elapsed = 0.0  # seconds since the last correction

    @property
    def _calibrates(self) -> bool:
        p = self.params
        return bool(p.scale_sigma or p.scale_walk or p.gyro_bias_sigma or p.gyro_bias_walk
                    or p.scale_adapt_distance or p.bias_adapt_time or p.gyro_scale_adapt_angle
                    or p.crab_adapt_distance)

    def resampled(self, indices: np.ndarray) -> None:
        """Follow the particles through resampling: particle ``i`` is now old ``indices[i]``."""
        if self.scale.shape[0]:
            self.scale = self.scale[indices].copy()
            self.bias = self.bias[indices].copy()
            self.gscale = self.gscale[indices].copy()
            self.crab = self.crab[indices].copy()

    def corrected(self, before: np.ndarray, after: np.ndarray) -> None:
        """The observation model moved the ``(N, 3)`` poses ``before`` to ``after``.

        With ``scale_adapt_distance`` / ``bias_adapt_time``, each particle's calibration takes a
        share of its own correction (an integral term beside the matcher's proportional one):
        a scale too small by ``e`` leaves the pose ``e * D`` short after ``D`` metres, which the
        matcher pulls forward; the scale then moves by ``e * D / scale_adapt_distance``.
        """
        p = self.params
        driven, self._driven = self._driven, 0.0
        turned, self._turned = self._turned, 0.0
        elapsed, self._elapsed = self._elapsed, 0.0
        if self.scale.shape[0] != before.shape[0]:
            return  # no calibration drawn yet (or off)
        move = relative_poses(before, after)  # along, across the heading; yaw
        along, across, yaw = move[:, 0], move[:, 1], move[:, 2]
        if p.adapt_gate_m > 0.0:
            along = np.where(np.abs(along) <= p.adapt_gate_m, along, 0.0)
            across = np.where(np.abs(across) <= p.adapt_gate_m, across, 0.0)
        if p.crab_adapt_distance > 0.0 and driven != 0.0:
            self.crab += np.sign(driven) * across / p.crab_adapt_distance
            if p.crab_max_deg > 0.0:
                bound = np.deg2rad(p.crab_max_deg)
                np.clip(self.crab, -bound, bound, out=self.crab)
        if p.adapt_gate_deg > 0.0:
            yaw = np.where(np.abs(yaw) <= np.deg2rad(p.adapt_gate_deg), yaw, 0.0)
        if p.scale_adapt_distance > 0.0 and driven != 0.0 and not self._degenerate(after):
            self.scale += np.sign(driven) * along / p.scale_adapt_distance
            if p.scale_max_error > 0.0:
                np.clip(self.scale, 1.0 - p.scale_max_error, 1.0 + p.scale_max_error,
                        out=self.scale)
        if p.gyro_scale_adapt_angle > 0.0 and turned != 0.0:
            # The yaw error of the step is b*t + g*A: the turn's share of a correction is what a
            # scale error explains next to the bias bound's (or a 10 deg/h bias's) share.
            b_ref = p.gyro_bias_max or 5e-5
            w = abs(turned) / (abs(turned) + b_ref * elapsed / (p.gyro_scale_max_error or 0.01))
            self.gscale -= np.sign(turned) * w * yaw / p.gyro_scale_adapt_angle
            if p.gyro_scale_max_error > 0.0:
                np.clip(self.gscale, -p.gyro_scale_max_error, p.gyro_scale_max_error,
                        out=self.gscale)
        if p.bias_adapt_time > 0.0:
            self.bias -= yaw / p.bias_adapt_time
            if p.gyro_bias_max > 0.0:
                np.clip(self.bias, -p.gyro_bias_max, p.gyro_bias_max, out=self.bias)

    def _degenerate(self, poses: np.ndarray) -> bool:
        """The cloud is ``adapt_degenerate_ratio`` times longer along the heading than across it
        (and over 1 cm): the scans do not pin the position along the track."""
        ratio = self.params.adapt_degenerate_ratio
        if ratio <= 0.0 or poses.shape[0] < 2:
            return False
        h = float(np.arctan2(np.sin(poses[:, 2]).mean(), np.cos(poses[:, 2]).mean()))
        d = poses[:, :2] - poses[:, :2].mean(axis=0)
        c, s = np.cos(h), np.sin(h)
        along = float(np.std(d[:, 0] * c + d[:, 1] * s))
        across = float(np.std(d[:, 1] * c - d[:, 0] * s))
        return along >= 0.01 and along >= ratio * across

    def state_dict(self) -> dict[str, Any]:
        return {"scale": self.scale.copy(), "bias": self.bias.copy(), "gscale": self.gscale.copy(),
                "crab": self.crab.copy(),
                "driven": self._driven, "turned": self._turned, "elapsed": self._elapsed}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.scale = np.array(state.get("scale", np.zeros(0)), dtype=np.float64)
        self.bias = np.array(state.get("bias", np.zeros(0)), dtype=np.float64)
        self.gscale = np.array(state.get("gscale", np.zeros(self.scale.shape[0])), dtype=np.float64)
        self.crab = np.array(state.get("crab", np.zeros(self.scale.shape[0])), dtype=np.float64)
        self._driven = float(state.get("driven", 0.0))
        self._turned = float(state.get("turned", 0.0))
        self._elapsed = float(state.get("elapsed", 0.0))

    # ------------------------------------------------------------------ bind

    def bind(self, sequence: Sequence, times: np.ndarray) -> None:
        times = np.asarray(times, dtype=np.int64)
        enc = sequence.encoder
        cal = sequence.calibration.encoder
        if enc is None:
            raise DataError(source_of(sequence, "encoder"),
                            f"motion {self.name!r} needs wheel encoder data (encoder stream: t_ns, "
                            "cumulative left/right ticks); this data set has none -- for odometry "
                            "logs use motion 'odometry'")
        if cal is None:
            raise DataError(source_of(sequence, "calibration"),
                            f"motion {self.name!r} needs the encoder calibration (resolution, "
                            "wheel diameters, wheel base); this data set has none")
        for field, value in (("resolution", cal.resolution), ("d_left", cal.d_left),
                             ("d_right", cal.d_right), ("wheel_base", cal.wheel_base)):
            if not (np.isfinite(value) and value > 0):
                raise DataError(source_of(sequence, "calibration"),
                                f"encoder {field} must be a positive number, got {value!r}")
        ticks = np.asarray(enc.ticks)
        if ticks.ndim != 2 or ticks.shape[1] != 2 or ticks.shape[0] != np.asarray(enc.t).shape[0]:
            raise DataError(source_of(sequence, "encoder"),
                            f"ticks must be (N, 2) for N={np.asarray(enc.t).shape[0]} time stamps, "
                            f"got shape {ticks.shape}")
        keep = usable_samples(enc.t, sequence, "encoder")
        t_enc = np.asarray(enc.t, dtype=np.int64)[keep]
        ticks = ticks[keep].astype(np.int64)

        # The model's span: before the first / after the last encoder sample nothing moves.
        clipped = np.clip(times, t_enc[0], t_enc[-1])
        m_l, m_r = cal.metres_per_tick()
        cum_l = interp_ns(clipped, t_enc, (ticks[:, 0] - ticks[0, 0]).astype(np.float64) * m_l)
        cum_r = interp_ns(clipped, t_enc, (ticks[:, 1] - ticks[0, 1]).astype(np.float64) * m_r)
        d_l, d_r = increments(cum_l), increments(cum_r)
        ds = 0.5 * (d_l + d_r)

        fog = sequence.fog
        if self.params.use_fog and fog is not None:
            dyaw = fog_yaw_increments(sequence, clipped)
            self.yaw_source = "fog"
        else:
            dyaw = (d_r - d_l) / cal.wheel_base
            self.yaw_source = "wheels"

        dt = np.zeros(times.shape[0])
        dt[1:] = np.maximum(np.diff(clipped), 0).astype(np.float64) / NS_PER_S
        p = self.params
        self.ds, self.dyaw, self.dt = ds, dyaw, dt
        self._sd_ds = np.sqrt(p.sigma_v ** 2 * dt + p.alpha_v ** 2 * np.abs(ds))
        self._sd_dyaw = np.sqrt(p.sigma_w ** 2 * dt + p.alpha_w ** 2 * np.abs(ds)
                                + p.alpha_turn ** 2 * np.abs(dyaw))

    # ------------------------------------------------------------------ predict

    def predict(self, poses: np.ndarray, k: int) -> None:
        if k <= 0:
            return
        if k >= self.ds.shape[0]:
            raise IndexError(f"motion {self.name!r}: step {k} beyond the {self.ds.shape[0]} bound times")
        n = poses.shape[0]
        if self._work.shape[1] != n:
            self._work = np.empty((4, n))
        ds_p, dyaw_p, a, b = self._work
        sd_ds, sd_dyaw = self._sd_ds[k], self._sd_dyaw[k]
        if sd_ds > 0.0:
            self.rng.standard_normal(out=ds_p)
            ds_p *= sd_ds
            ds_p += self.ds[k]
        else:
            ds_p.fill(self.ds[k])
        if sd_dyaw > 0.0:
            self.rng.standard_normal(out=dyaw_p)
            dyaw_p *= sd_dyaw
            dyaw_p += self.dyaw[k]
        else:
            dyaw_p.fill(self.dyaw[k])
        if self._calibrates:
            self._apply_calibration(ds_p, dyaw_p, k, n)
        # chord of the arc: ds * sin(h)/h with h = dyaw/2 (np.sinc is sin(pi x)/(pi x))
        np.multiply(dyaw_p, 0.5 / np.pi, out=a)
        a[:] = np.sinc(a)
        a *= ds_p  # chord length
        np.multiply(dyaw_p, 0.5, out=b)
        b += poses[:, 2]  # mid-step heading
        if self.crab.shape[0] == n and self.params.crab_adapt_distance:
            b += self.crab  # the direction of travel
        poses[:, 0] += a * np.cos(b)
        poses[:, 1] += a * np.sin(b)
        poses[:, 2] = wrap_angle(poses[:, 2] + dyaw_p)

    def _apply_calibration(self, ds_p: np.ndarray, dyaw_p: np.ndarray, k: int, n: int) -> None:
        """Each particle's own scale and gyro bias (drawn at the first step, then walking)."""
        p = self.params
        if self.scale.shape[0] != n:
            self.scale = np.ones(n)
            self.bias = np.zeros(n)
            self.gscale = np.zeros(n)
            self.crab = np.zeros(n)
            if p.scale_sigma or p.gyro_bias_sigma:
                self.scale += p.scale_sigma * self.rng.standard_normal(n)
                self.bias += p.gyro_bias_sigma * self.rng.standard_normal(n)
        ds_nominal = self.ds[k]
        self._driven += ds_nominal
        self._turned += self.dyaw[k]
        self._elapsed += self.dt[k]
        ds_p += ds_nominal * (self.scale - 1.0)
        if p.gyro_scale_adapt_angle:
            dyaw_p -= self.dyaw[k] * self.gscale / (1.0 + self.gscale)
        dyaw_p -= self.bias * self.dt[k]
        if p.scale_walk > 0.0 and ds_nominal != 0.0:
            self.scale += p.scale_walk * np.sqrt(abs(ds_nominal)) * self.rng.standard_normal(n)
        if p.gyro_bias_walk > 0.0 and self.dt[k] > 0.0:
            self.bias += p.gyro_bias_walk * np.sqrt(self.dt[k]) * self.rng.standard_normal(n)
