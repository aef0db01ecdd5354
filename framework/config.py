"""Run configuration: pydantic models, YAML loading, ``--set`` overrides, resolved dumps.

Validation happens in two steps: the structure (this module's models), then each component's
params against its own ``Params`` (``resolve``). Errors name the file, the key path and what is
allowed, one line per problem.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model

from pfslam import yamlload
from pfslam.errors import ConfigError
from pfslam.registry import Registry, format_validation_error

from pfslam.components import ROLES

#: the config keys that select a component: one per role
COMPONENT_KEYS: tuple[str, ...] = tuple(r.name for r in ROLES)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ComponentSpec(_Strict):
    name: str = Field(description="registered component name (see `pfslam plugins`)")
    params: dict[str, Any] = Field(default_factory=dict, description="the component's parameters")


class ScanSpec(_Strict):
    """How raw lidar ranges become the endpoints that the observation model and mapper use."""

    min_range: float = Field(1.0, ge=0.0, description="ranges below are discarded (m)")
    max_range: float | None = Field(
        None, gt=0.0, description="ranges above are discarded (m); default: the sensor's max range"
    )
    z_min: float | None = Field(
        0.5, description="endpoints lower than this in the vehicle frame are ground hits (m): "
                         "the KAIST lidar is rolled 142 deg, its beams sweep up and forward"
    )
    z_max: float | None = Field(
        30.0, description="endpoints higher than this in the vehicle frame are dropped (m)"
    )
    free_range: float = Field(
        0.0, ge=0.0,
        description="no-return beams mark free space up to this distance (m); 0 disables",
    )
    beam_stride: int = Field(1, ge=1, description="use every k-th beam")
    edge_jump: float = Field(
        0.0, ge=0.0,
        description="the observation model does not score an endpoint whose neighbouring beam "
                    "returned nothing or a range that differs by more than this fraction of its "
                    "own (0 disables): such points lie on an object's silhouette or on the edge of "
                    "its shadow, where they depend on where the sensor stands (a tilted lidar's "
                    "beam leaving a car's roof slides along the car as the vehicle drives), not on "
                    "fixed structure; the mapper still uses them",
    )
    mount_yaw_warmup: float = Field(
        0.0, ge=0.0,
        description="estimate the lidar's mounting yaw from the first this many metres (0: trust "
                    "the calibration): the run drives the filter over them, reads the angle "
                    "between travel and heading off its path (a lidar turned by d places the "
                    "vehicle travelling at -d to its heading), turns the lidar's extrinsic by it "
                    "and starts again at scan 0 (pfslam.mount)",
    )
    observe_margin: float = Field(
        0.0, ge=0.0,
        description="the observation model scores only endpoints at least this far (m) inside the "
                    "mapped band: range <= max_range - margin and z <= z_max - margin. The edge of "
                    "the band is the edge of what earlier scans mapped, where points have no map "
                    "to match yet and drag the correlation backwards; the mapper still uses all",
    )


class OutputSpec(_Strict):
    dir: str = Field("runs", description="parent directory of run directories")
    name: str | None = Field(None, description="run directory name; default: a time stamp")
    map_png: bool = True


class CheckpointSpec(_Strict):
    every: int = Field(0, ge=0, strict=True, description="save the filter state every N scans; 0 disables")


class _RunSettings(_Strict):
    # strict: YAML's `true` is not the integer 1
    seed: int = Field(0, ge=0, lt=2 ** 63, strict=True,
                      description="seed of every random number in the run (0 .. 2^63-1)")
    particles: int = Field(100, ge=1, le=1_000_000, strict=True, description="number of particles")
    update_every: int = Field(1, ge=1, strict=True, description="weight update on every k-th scan")
    max_scans: int | None = Field(None, ge=1, strict=True, description="stop after this many scans")
    map_pose: Literal["best", "mean"] = Field(
        "best", description="pose that updates the map and the trajectory: the most likely "
                            "particle, or the weighted mean of all particles")


class _RunTail(_Strict):
    scan: ScanSpec = ScanSpec()
    output: OutputSpec = OutputSpec()
    checkpoint: CheckpointSpec = CheckpointSpec()


class _RunBase(_Strict):
    def component(self, role: str) -> ComponentSpec:
        """The config block of ``role`` (one of the roles table's names)."""
        return getattr(self, role)


def _run_fields() -> dict[str, Any]:
    out: dict[str, Any] = {n: (f.annotation, f) for n, f in _RunSettings.model_fields.items()}
    for role in ROLES:
        out[role.name] = (ComponentSpec, Field(
            default_factory=lambda r=role: ComponentSpec(name=r.default),
            description=f"the {role.name} component: its name and params"))
    out.update({n: (f.annotation, f) for n, f in _RunTail.model_fields.items()})
    return out


#: The run configuration: the run's settings, one component block per role of the roles table
#: (in its order), then how scans are filtered, outputs and checkpoints.
RunConfig = create_model("RunConfig", __base__=_RunBase, __module__=__name__, **_run_fields())


# --------------------------------------------------------------------------- loading


def default_config_path() -> Path:
    """``configs/default.yaml`` of the source tree, or the copy installed with the package."""
    env = os.environ.get("PFSLAM_DEFAULT_CONFIG")
    if env:
        return Path(env)
    return Path(str(resources.files("pfslam.configs").joinpath("default.yaml")))


def config_dir() -> Path:
    return default_config_path().parent


def find_config(name_or_path: str | Path) -> Path:
    """A path, or the name of a shipped config (``dead-reckoning`` -> configs/dead-reckoning.yaml)."""
    p = Path(name_or_path)
    if p.exists():
        return p
    for cand in (config_dir() / f"{name_or_path}", config_dir() / f"{name_or_path}.yaml"):
        if cand.exists():
            return cand
    shipped = ", ".join(sorted(q.stem for q in config_dir().glob("*.yaml")))
    raise ConfigError(f"{name_or_path}: no such config file (shipped configs: {shipped})")


def read_yaml(path: Path) -> dict[str, Any]:
    """A config file's mapping (read with :mod:`pfslam.yamlload`'s limits)."""
    data = yamlload.read_file(path)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of config keys, got {type(data).__name__}")
    return data


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"mapper.params.resolution=0.25"`` -> (["mapper", "params", "resolution"], 0.25)."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected KEY.PATH=VALUE")
    key, _, raw = text.partition("=")
    parts = [p for p in key.strip().split(".")]
    if not key.strip() or any(not p for p in parts):
        raise ConfigError(f"--set {text!r}: empty key path")
    try:
        value = yamlload.load_text(raw, f"--set {key.strip()}") if raw.strip() else None
    except ConfigError as e:
        if "invalid YAML" not in str(e):
            raise  # an alias bomb or a duplicate key, not a plain string
        value = raw
    return parts, value


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply ``KEY.PATH=VALUE`` overrides in order.

    ``ROLE.name=X`` that switches a component to another one drops the params of the one it
    replaces (they mean nothing to the new component); params set by earlier overrides in the
    same list are kept, so ``ROLE.params.k=v ROLE.name=X`` and the reverse order agree.
    """
    roles = COMPONENT_KEYS
    set_here: dict[str, dict[str, Any]] = {}  # role -> params given by these overrides
    for ov in overrides:
        parts, value = parse_override(ov)
        if len(parts) >= 3 and parts[0] in roles and parts[1] == "params":
            set_here.setdefault(parts[0], {})[parts[2]] = None
        if len(parts) == 2 and parts[0] in roles and parts[1] == "name":
            block = data.get(parts[0])
            if isinstance(block, dict) and block.get("name") != value:
                params = block.get("params")
                keep = set_here.get(parts[0], {})
                block["params"] = ({k: v for k, v in params.items() if k in keep}
                                   if isinstance(params, dict) else {})
        set_path(data, parts, value, f"--set {ov!r}")
    return data


def set_path(data: dict[str, Any], parts: list[str], value: Any, where: str) -> None:
    """``data[parts[0]][parts[1]]... = value``, making the missing mappings on the way; a key on
    the way that is not a mapping is an error naming ``where`` and the key path."""
    node = data
    for i, p in enumerate(parts[:-1]):
        nxt = node.get(p)
        if nxt is None:
            nxt = node[p] = {}
        if not isinstance(nxt, dict):
            raise ConfigError(f"{where}: {'.'.join(parts[: i + 1])} is a {type(nxt).__name__}, "
                              "not a mapping")
        node = nxt
    node[parts[-1]] = value


def validate_structure(data: dict[str, Any], source: str) -> RunConfig:
    try:
        return RunConfig.model_validate(data)
    except ValidationError as e:
        raise ConfigError(format_validation_error(e, "", source)) from None


def merge_config(base: dict[str, Any], child: dict[str, Any]) -> dict[str, Any]:
    """``child`` laid over ``base``: mappings merge key by key, anything else is replaced.

    A component block whose ``name`` differs from the base's replaces the base's block whole:
    the params of one component mean nothing to another.
    """
    out = dict(base)
    for key, value in child.items():
        old = out.get(key)
        if isinstance(value, dict) and isinstance(old, dict):
            if key in COMPONENT_KEYS and "name" in value and value["name"] != old.get("name"):
                out[key] = value
            else:
                out[key] = merge_config(old, value)
        else:
            out[key] = value
    return out


def read_config_data(path: Path, _chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """A config file's mapping with its ``extends:`` chain resolved (the parent first).

    ``extends`` names a shipped config (``default``) or a path relative to the file's folder.
    """
    data = read_yaml(path)
    parent = data.pop("extends", None)
    if parent is None:
        return data
    if not isinstance(parent, str) or not parent.strip():
        raise ConfigError(f"{path}: extends: expected the name or path of a config, got {parent!r}")
    here = path.resolve()
    # a file beside this one first, then a shipped config; not this file itself (`extends: carmen`
    # in a carmen.yaml of one's own means the shipped one). exists(), not is_file(): a FIFO or
    # directory named there is refused by read_yaml, not skipped
    local = [c for c in (path.parent / parent, path.parent / f"{parent}.yaml")
             if c.exists() and c.resolve() != here]
    try:
        target = local[0] if local else find_config(parent)
    except ConfigError as e:
        raise ConfigError(f"{path}: extends: {e}") from None
    if target.resolve() in _chain + (here,):
        cycle = " -> ".join(str(c) for c in _chain + (here, target.resolve()))
        raise ConfigError(f"{path}: extends: a cycle: {cycle}")
    return merge_config(read_config_data(target, _chain + (here,)), data)


def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> tuple[RunConfig, str]:
    """Load a config file (default: configs/default.yaml) with its ``extends`` chain and
    overrides; structure only."""
    p = default_config_path() if path is None else find_config(path)
    data = apply_overrides(read_config_data(p), list(overrides or []))
    return validate_structure(data, str(p)), str(p)


def override(cfg: RunConfig, overrides: list[str], source: str) -> RunConfig:
    """``cfg`` with ``--set`` overrides applied (structure validated again)."""
    data = apply_overrides(cfg.model_dump(mode="json"), overrides)
    return validate_structure(data, source)


def resolve(cfg: RunConfig, registry: Registry, source: str) -> RunConfig:
    """Second step: every component's params validated and filled with their defaults."""
    out = cfg.model_copy(deep=True)
    for key in COMPONENT_KEYS:
        spec: ComponentSpec = out.component(key)
        params = registry.params(key, spec.name, spec.params, key=f"{key}.params", source=source)
        spec.params = params.model_dump(mode="json")
    return out


def dump_config(cfg: RunConfig) -> str:
    return yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)


def _check_data_path(path: Path) -> None:
    """``--data``: an existing file or directory (a FIFO or device would block a detector)."""
    import stat

    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        raise ConfigError(f"--data {path}: no such file or directory") from None
    except OSError as e:
        raise ConfigError(f"--data {path}: cannot read: {e.strerror or e}") from None
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        from pfslam.guards import check_regular

        check_regular(path, "a data set file or directory", error=ConfigError)


def load_config_for(config: str | Path | None, overrides: list[str] | None, data: Path | None,
                    plugins: Any) -> tuple[RunConfig, str]:
    """The config of ``pfslam run [CONFIG] [--data PATH] [--set ...]``, structure only.

    With ``data``, the dataset plugin that recognizes the path (``pfslam_detect_dataset``)
    supplies the dataset block, and its suggested config is the base unless ``config`` is given;
    the overrides apply last, so ``--set dataset.params.X`` still applies. ``plugins`` is a loaded
    :class:`pfslam.manager.Plugins`.
    """
    if data is None:
        return load_config(config, overrides or [])
    _check_data_path(Path(data).expanduser())
    spec = plugins.call("pfslam_detect_dataset", path=Path(data).expanduser().resolve())
    if spec is None:
        names = ", ".join(plugins.registry.names("dataset"))
        raise ConfigError(f"{data}: no dataset plugin recognizes this path (installed: {names})")
    spec = dict(spec)
    base = spec.pop("config", None)
    cfg, source = load_config(config if config is not None else base)
    cfg = cfg.model_copy(update={"dataset": ComponentSpec(**spec)})
    return override(cfg, list(overrides or []), source), source
