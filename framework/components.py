"""The roles of pfslam and the contract of each.

A component is a class with

* ``name: ClassVar[str]`` -- what a config selects it by;
* ``summary: ClassVar[str]`` -- one line for ``pfslam plugins``;
* ``Params`` -- a pydantic model with ``extra="forbid"``: its fields are the component's whole
  configuration, with defaults and descriptions;
* ``__init__(self, params, *, rng)`` -- built from its params (never from the whole config) and a
  ``numpy.random.Generator`` of its own.

Every component subclasses :class:`Component` (or a role's base class derived from it): the
base carries the optional members of every role with their no-op defaults, so the framework
calls them without probing for them, and a misspelt override is caught when the class is
registered. The role's Protocol below is the contract of the required methods. The numerical
methods take and return numpy arrays, vectorized over particles.

:data:`ROLES` is the one table of roles: the config's component fields, their defaults, the
order in which the roles' random generators are derived from the seed and which roles' state a
checkpoint holds all come from it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel, ConfigDict

from pfslam.types import (
    GridGeometry,
    MapView,
    OccupancyGrid,
    Scan,
    Sequence,
    StereoResult,
    StereoRig,
)

class Params(BaseModel):
    """Base of every component's ``Params``: unknown keys are errors, values are validated."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class Component:
    """Base of every component. The members below the constructor are optional: each role uses
    the ones the :data:`ROLES` table lists for it, and a component overrides those it needs."""

    name: ClassVar[str] = ""
    summary: ClassVar[str] = ""
    Params: ClassVar[type[BaseModel]] = Params

    #: observation: ``False`` marks a model that never weighs (dead reckoning's ``none``): the
    #: filter then skips the update and counts no weight updates.
    weights_particles: ClassVar[bool] = True
    #: loop_closure: ``False`` marks a back end that never changes the trajectory: the runner
    #: then skips it and keeps the filter's map.
    closes: ClassVar[bool] = True
    #: stereo: the last ``compute``'s stage times in seconds (``{"match": s}``), for the texture
    #: pass's report; ``None``: not timed
    last_timings: dict[str, float] | None = None
    #: texture: the ground points painted so far, for the texture pass's report; ``None``: not
    #: counted
    points_painted: int | None = None
    #: mapper: ``True`` marks a mapper that keeps a map per particle (Rao-Blackwellized): the
    #: filter then calls :meth:`update_particles` instead of ``update``, the observation model's
    #: :meth:`update_per_particle` with :meth:`view_of`, and :meth:`resampled` on the mapper;
    #: the run's trajectory is :meth:`particle_path`.
    per_particle: ClassVar[bool] = False

    def __init__(self, params: BaseModel, *, rng: np.random.Generator):
        self.params = params
        self.rng = rng

    # Components with internal state (a map, a counter) override these for checkpoints.
    def state_dict(self) -> dict[str, Any]:
        """This component's state as arrays, numbers and strings (for checkpoints)."""
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned."""
        return None

    # motion, observation and a per-particle mapper: per-particle state follows the particles
    def resampled(self, indices: np.ndarray) -> None:
        """After resampling: new particle ``i`` is old particle ``indices[i]``."""
        return None

    # motion: learn a calibration from the observation model's corrections
    def corrected(self, before: np.ndarray, after: np.ndarray) -> None:
        """After each observation update: the ``(N, 3)`` poses before and after the observation
        model refined them (equal where it does not move poses). Only called on a component
        that overrides it (the filter then keeps a copy of the poses before the update)."""
        return None

    # observation: score each particle against its own map (a per-particle mapper's)
    def update_per_particle(self, poses: np.ndarray, log_weights: np.ndarray, scan: Scan,
                            view_of: Callable[..., MapView]) -> None:
        """Like ``update``, but particle ``i`` is scored against ``view_of(i, box)``: its own
        map's bitmap over the world box ``(x0, y0, x1, y1)`` (``box=None``: all of it), which
        is ``empty`` before that map holds a scan. Called only when the mapper is
        :attr:`per_particle`; a model that does not override it cannot run with such a mapper."""
        return None

    # mapper with per_particle = True
    def update_particles(self, poses: np.ndarray, scan: Scan, best: int) -> None:
        """Integrate ``scan`` into each particle's map from its own ``(N, 3)`` pose and record
        the poses as this scan's row of the particles' ancestry; particle ``best`` is the one
        whose map ``grid()`` returns and whose path :meth:`particle_path` reads."""
        return None

    def view_of(self, i: int, box: tuple[float, float, float, float] | None = None) -> MapView | None:
        """Particle ``i``'s occupancy bitmap over a world box (see :meth:`update_per_particle`)."""
        return None

    def particle_path(self) -> np.ndarray | None:
        """``(scans, 3)``: the best particle's whole path, read back from the ancestry."""
        return None

    def memory(self) -> dict[str, Any]:
        """JSON-able memory figures (``metrics.json``'s ``mapper_memory``, per-particle mappers)."""
        return {}

    # observation: how well the last update's scan fitted the map (the run's health record)
    def last_match_quality(self) -> float | None:
        """After an update: the fraction (0-1) of the scan's endpoints that the map explains at
        the best particle (1: every endpoint on a mapped surface). ``None``: not computed. Must
        be cheap: it is read after every update."""
        return None

    # observation: which direction the last update's scan left open (the run's health record)
    def last_match_information(self) -> tuple[float, float, float] | None:
        """After an update: ``(ratio, vx, vy)`` of the scan matched against the map at the best
        particle. ``ratio`` (0-1) is the smaller over the larger eigenvalue of the translation's
        information (the curvature of the model's log-likelihood in x, y; 0: a straight
        corridor, 1: a room) and ``(vx, vy)`` the unit world-frame direction of the smaller one,
        the direction the scan pins least. ``None``: not computed. Must be cheap: it is read
        after every update."""
        return None


def overrides(obj: object, member: str) -> bool:
    """Whether ``obj``'s class overrides the optional ``member`` of :class:`Component`."""
    return getattr(type(obj), member) is not getattr(Component, member)


# --------------------------------------------------------------------------- dataset


@runtime_checkable
class Dataset(Protocol):
    name: ClassVar[str]

    def load(self) -> Sequence:
        """Read (or generate) the data; raise ``DataError`` naming file and row on bad input."""
        ...


# --------------------------------------------------------------------------- motion


@runtime_checkable
class MotionModel(Protocol):
    name: ClassVar[str]

    def bind(self, sequence: Sequence, times: np.ndarray) -> None:
        """Precompute the controls between consecutive filter times ``times`` (int64 ns).

        ``times[0]`` is where the filter starts; step ``k >= 1`` moves from ``times[k-1]`` to
        ``times[k]``, integrating every motion sample (encoder, FOG, odometry) in between. Raise
        ``DataError`` if the sequence lacks the streams this model needs.
        """
        ...

    def predict(self, poses: np.ndarray, k: int) -> None:
        """Advance ``(N, 3)`` poses in place by step ``k``, with this model's noise.

        A model that keeps state per particle (e.g. each particle's own wheel scale) overrides
        :meth:`Component.resampled`; one that learns its calibration from the scan matcher
        overrides :meth:`Component.corrected`.
        """
        ...


# --------------------------------------------------------------------------- observation


@runtime_checkable
class ObservationModel(Protocol):
    """See :attr:`Component.weights_particles` for a model that never weighs."""

    name: ClassVar[str]

    def update(self, poses: np.ndarray, log_weights: np.ndarray, scan: Scan, view: MapView) -> None:
        """Weight particles by the scan's agreement with the map, in place.

        May refine ``poses`` (the best offset of the correlation search) and adds the
        log-likelihood to ``log_weights``. Does nothing useful on an empty map.
        """
        ...


# --------------------------------------------------------------------------- resampler


@runtime_checkable
class Resampler(Protocol):
    name: ClassVar[str]

    def should_resample(self, weights: np.ndarray) -> bool:
        """True when resampling is due (N_eff / N below the threshold)."""
        ...

    def indices(self, weights: np.ndarray) -> np.ndarray:
        """``(N,)`` int64 indices drawn according to the normalized ``weights``."""
        ...


class ResamplerBase(Component):
    """Shared threshold logic: subclasses implement ``indices``. Params need ``neff_threshold``."""

    def should_resample(self, weights: np.ndarray) -> bool:
        n = weights.shape[0]
        if n <= 1:
            return False
        neff = 1.0 / float(np.sum(weights * weights))
        return neff / n < float(self.params.neff_threshold) or float(self.params.neff_threshold) >= 1.0

    def indices(self, weights: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


# --------------------------------------------------------------------------- mapper


@runtime_checkable
class Mapper(Protocol):
    name: ClassVar[str]

    def update(self, pose: np.ndarray, scan: Scan) -> None:
        """Integrate ``scan`` seen from the vehicle ``pose`` (x, y, yaw) into the map."""
        ...

    def view(self) -> MapView:
        """The occupancy bitmap the observation model correlates against."""
        ...

    def grid(self) -> OccupancyGrid:
        """The log-odds map as one dense grid (for output and evaluation)."""
        ...


# --------------------------------------------------------------------------- stereo & texture


@runtime_checkable
class StereoMatcher(Protocol):
    name: ClassVar[str]

    def compute(self, left: np.ndarray, right: np.ndarray, rig: StereoRig) -> StereoResult:
        """Disparity and coloured 3D points (left camera frame) from one stored image pair."""
        ...


@runtime_checkable
class StagedStereoMatcher(StereoMatcher, Protocol):
    """A stereo component whose ``compute`` is split in three stages (optional).

    ``compute(l, r, rig)`` must equal ``stage_finish(stage_match(stage_prepare(l, r, rig)))``.
    The texture pass then overlaps the stages of consecutive frames on three threads: frame k+1 is
    prepared and frame k-1 finished while frame k is matched. Each stage is called from one
    thread only, in frame order, but different stages run at the same time, so the object handed
    from stage to stage must carry the frame's data and share no buffer with another frame. A
    ``match_s`` attribute on it (seconds), if present, is reported as the matcher's time.
    """

    def stage_prepare(self, left: np.ndarray, right: np.ndarray, rig: StereoRig) -> Any:
        """Work before matching (demosaicing, rectification); returns the frame's state."""
        ...

    def stage_match(self, frame: Any) -> Any:
        """The matching itself."""
        ...

    def stage_finish(self, frame: Any) -> StereoResult:
        """Work after matching (reprojection): the frame's result.

        A component that declares ``finishes_in_world`` (see :class:`StereoBase`) is called as
        ``stage_finish(frame, world_from_camera=(R, t))``, the raw left camera's pose in the world
        (``p_world = R p_camera + t``), and returns the points in the world frame
        (``StereoResult.in_world``), so that they are written once, not reprojected and then
        transformed.
        """
        ...


#: the optional features a stereo component declares as ``ClassVar[bool]`` (see :class:`StereoBase`)
STEREO_CAPABILITIES: tuple[str, ...] = ("concurrent_match", "finishes_in_world")


class StereoBase(Component):
    """Base of a stereo component: its declared capabilities, each off unless the class sets it.

    Both concern a :class:`StagedStereoMatcher`; the texture pass reads them through
    :func:`stereo_capability`, which only checks that the methods do not contradict them. A class
    attribute spelt close to a capability's name is an error at class creation (a typo would
    switch the capability off).
    """

    #: ``stage_match`` may be called for different frames on several threads at once (each frame
    #: object then carries all of its own state)
    concurrent_match: ClassVar[bool] = False
    #: ``stage_finish`` takes ``world_from_camera=(R, t)`` and then returns world-frame points
    finishes_in_world: ClassVar[bool] = False

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        _check_capability_names(cls)


def _check_capability_names(cls: type) -> None:
    import difflib

    from pfslam.errors import PluginError

    for attr in vars(cls):
        near = difflib.get_close_matches(attr, STEREO_CAPABILITIES, n=1, cutoff=0.8)
        if near and attr != near[0]:
            raise PluginError(f"stereo class {cls.__qualname__}: attribute {attr!r} is not a stereo "
                              f"capability; did you mean {near[0]!r}? (declared: "
                              f"{', '.join(STEREO_CAPABILITIES)})")


def stereo_capability(stereo: Any, capability: str) -> bool:
    """Whether the stereo component ``stereo`` declares ``capability`` (default: no).

    Raises ``ValueError`` for a name not in :data:`STEREO_CAPABILITIES`, and ``PluginError`` when
    the declaration is not a bool or the component lacks the stages (or, for
    ``finishes_in_world``, ``stage_finish``'s ``world_from_camera`` parameter) it concerns. A
    component that does not subclass :class:`StereoBase` declares it the same way, as a class
    attribute.
    """
    from pfslam.errors import PluginError

    if capability not in STEREO_CAPABILITIES:
        raise ValueError(f"unknown stereo capability {capability!r}; declared: {', '.join(STEREO_CAPABILITIES)}")
    name = getattr(stereo, "name", type(stereo).__name__)
    if not isinstance(stereo, StereoBase):
        _check_capability_names(type(stereo))
    value = getattr(type(stereo), capability, False)
    if not isinstance(value, bool):
        raise PluginError(f"stereo {name!r}: {capability} must be a bool, got {value!r}")
    if value and not isinstance(stereo, StagedStereoMatcher):
        raise PluginError(f"stereo {name!r} declares {capability} but has no stage_prepare / "
                          "stage_match / stage_finish")
    if value and capability == "finishes_in_world" and not _takes(stereo.stage_finish, "world_from_camera"):
        raise PluginError(f"stereo {name!r} declares finishes_in_world but its stage_finish takes no "
                          "world_from_camera")
    return value


def _takes(fn: Any, parameter: str) -> bool:
    """Whether ``fn`` accepts the keyword ``parameter`` (True when it has no inspectable signature)."""
    import inspect

    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return True
    return any(p.name == parameter or p.kind is p.VAR_KEYWORD for p in params)


def check_stereo_result(res: Any, name: str) -> StereoResult:
    """``res`` if it is a well-formed :class:`StereoResult` of stereo component ``name``, else a
    ``PluginError`` naming the component."""
    from pfslam.errors import PluginError

    if not isinstance(res, StereoResult):
        raise PluginError(f"stereo {name!r}: compute() returned {type(res).__name__}, not a StereoResult")
    pts = np.asarray(res.points)
    if pts.ndim != 2 or pts.shape[1] != 3 or np.asarray(res.colors).shape != pts.shape:
        raise PluginError(f"stereo {name!r}: points/colors must be (P, 3), got {pts.shape} and "
                          f"{np.asarray(res.colors).shape}")
    return res


@runtime_checkable
class TexturePainter(Protocol):
    name: ClassVar[str]

    def begin(self, geometry: GridGeometry) -> None:
        """Start a texture map with ``geometry`` (usually the occupancy grid's)."""
        ...

    def add_frame(self, points_world: np.ndarray, colors: np.ndarray, vehicle_pose: np.ndarray) -> None:
        """Paint the ground cells hit by ``(P, 3)`` world points with their RGB colours.

        The arrays are valid during the call only (the texture pass reuses them for the next
        frame): copy what you keep.
        """
        ...

    def result(self) -> tuple[np.ndarray, np.ndarray, GridGeometry]:
        """``(texture (3, H, W) uint8, count (H, W) int, geometry)``."""
        ...


# --------------------------------------------------------------------------- surface


@dataclass
class SurfaceMesh:
    """A coloured triangle mesh in the world frame (what a surface component makes)."""

    vertices: np.ndarray  # (V, 3) float32 or float64 (tsdf: float32)
    triangles: np.ndarray  # (T, 3) int32 vertex indices
    colors: np.ndarray  # (V, 3) uint8 RGB
    stats: dict[str, Any] | None = None  # JSON-able numbers for texture.json


@runtime_checkable
class SurfaceBuilder(Protocol):
    """Builds a surface mesh from the texture pass's stereo frames."""

    name: ClassVar[str]

    def begin(self) -> None:
        """Start an empty surface (the pass calls it before its first frame)."""
        ...

    def add_frame(self, points_world: np.ndarray, colors: np.ndarray, world_from_camera: np.ndarray,
                  intrinsics: tuple[float, float, float, float], size: tuple[int, int]) -> None:
        """Fuse one frame's ``(P, 3)`` world points and uint8 RGB colours, measured by a pinhole
        camera (``(fx, fy, cx, cy)`` px, ``size = (width, height)``) at the 4x4
        ``world_from_camera`` (camera x right, y down, z forward). The arrays are valid during the
        call only."""
        ...

    def result(self) -> SurfaceMesh | None:
        """The mesh of the frames fused (``None``: this component makes none)."""
        ...


# --------------------------------------------------------------------------- loop closure


@runtime_checkable
class LoopCloser(Protocol):
    """Corrects the filter's finished trajectory (a back end), e.g. with loop closures.

    See :attr:`Component.closes` for a component that never changes the trajectory.
    """

    name: ClassVar[str]

    def close(self, poses: np.ndarray, scans: Callable[[int], Scan],
              new_mapper: Callable[[], Mapper],
              progress: Callable[[int, int], None] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """The corrected ``(N, 3)`` poses of the filter's ``(N, 3)`` trajectory, and a report.

        ``scans(k)`` is scan ``k`` as the filter saw it (vehicle frame); ``new_mapper()`` an
        empty instance of the run's mapper, to map parts of the run. The report (JSON-able
        numbers) goes into ``metrics.json`` under ``loop_closure``. The runner rebuilds the map
        from the corrected poses.
        """
        ...


# --------------------------------------------------------------------------- the table of roles


@dataclass(frozen=True)
class Role:
    """One role: its config key, contract and default component."""

    name: str
    protocol: type
    default: str  # the component a config gets when it names none
    optional: tuple[str, ...] = ()  # optional members of Component that this role uses
    checkpointed: bool = False  # its state and random generator are part of the filter's state


_STATE = ("state_dict", "load_state_dict")

#: Every role, in the order their random generators are derived from the run's seed: a new role
#: goes last, so that the generators of the others stay what they were.
ROLES: tuple[Role, ...] = (
    Role("dataset", Dataset, "sim"),
    Role("motion", MotionModel, "diffdrive-fog", _STATE + ("resampled", "corrected"), True),
    Role("observation", ObservationModel, "correlation",
         _STATE + ("resampled", "weights_particles", "update_per_particle", "last_match_quality",
                   "last_match_information"),
         True),
    Role("resampler", Resampler, "systematic", _STATE, True),
    Role("mapper", Mapper, "logodds",
         _STATE + ("per_particle", "update_particles", "view_of", "resampled", "particle_path",
                   "memory"), True),
    Role("stereo", StereoMatcher, "sgbm", ("last_timings",)),
    Role("texture", TexturePainter, "ground-painter", _STATE + ("points_painted",)),
    Role("loop_closure", LoopCloser, "none", ("closes",)),
    Role("surface", SurfaceBuilder, "tsdf"),
)

ROLE_NAMES: tuple[str, ...] = tuple(r.name for r in ROLES)
ROLE: dict[str, Role] = {r.name: r for r in ROLES}
CHECKPOINTED: tuple[str, ...] = tuple(r.name for r in ROLES if r.checkpointed)
#: every optional member a role may use (for the registry's check of misspelt overrides)
OPTIONAL_MEMBERS: tuple[str, ...] = tuple(sorted({m for r in ROLES for m in r.optional}))
PROTOCOLS: dict[str, type] = {r.name: r.protocol for r in ROLES}
