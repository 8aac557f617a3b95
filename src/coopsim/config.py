"""Scenario schema: typed, frozen, validated; YAML is only its storage.

A scenario file is loaded into :class:`Scenario` (pydantic v2, ``extra="forbid"``,
strict types). Every mistake becomes a :class:`~coopsim.errors.ConfigError` that names
the field path, the value found and a hint. Cross-field checks (node numbers in range,
delay a whole number of control steps, ...) are made by :mod:`coopsim.build`.

Agents are numbered 1..m in files (0 is the virtual agent), 0..m-1 in code.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from coopsim.errors import ConfigError

PositiveFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]
Probability = Annotated[float, Field(ge=0, le=1)]


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class AgentsSpec(_Model):
    """The agents: wheeled robots (56) seen through (58)/(62), or chained-form agents (1)."""

    model: Literal["unicycle", "chained"] = "unicycle"
    n: Annotated[int, Field(ge=3)] = 3
    initial_poses: list[list[float]] | None = None
    initial_states: list[list[float]] | None = None
    formation: list[list[float]] | None = None

    @model_validator(mode="after")
    def _shape(self) -> AgentsSpec:
        if self.model == "unicycle":
            if self.initial_poses is None:
                raise ValueError(
                    "initial_poses is required for unicycle agents: [[x, y, theta], ...]"
                )
            if self.n != 3:
                raise ValueError("unicycle agents are chained form with n = 3; remove agents.n")
            if self.initial_states is not None:
                raise ValueError(
                    "initial_states is for chained agents; unicycles take initial_poses"
                )
            for i, p in enumerate(self.initial_poses):
                if len(p) != 3:
                    raise ValueError(f"initial_poses[{i}] must be [x, y, theta], got {p}")
            if self.formation is not None:
                if len(self.formation) != len(self.initial_poses):
                    raise ValueError(
                        f"formation has {len(self.formation)} offsets for "
                        f"{len(self.initial_poses)} robots; give one [px, py] per robot"
                    )
                for i, p in enumerate(self.formation):
                    if len(p) != 2:
                        raise ValueError(f"formation[{i}] must be [px, py], got {p}")
        else:
            if self.initial_states is None:
                raise ValueError("initial_states is required for chained agents: [[q1..qn], ...]")
            if self.initial_poses is not None or self.formation is not None:
                raise ValueError("initial_poses/formation are for unicycle agents")
            for i, s in enumerate(self.initial_states):
                if len(s) != self.n:
                    raise ValueError(f"initial_states[{i}] has {len(s)} entries; n = {self.n}")
        return self

    @property
    def m(self) -> int:
        rows = self.initial_poses if self.model == "unicycle" else self.initial_states
        return len(rows)


class GraphSpec(_Model):
    """A weighted digraph among the agents. Edge [l, j]: agent l's state reaches agent j."""

    family: Literal["edges", "path", "cycle", "complete", "star"] = "edges"
    directed: bool = False
    edges: list[list[int]] | None = None
    weights: PositiveFloat | list[PositiveFloat] = 1.0
    center: int = 1

    @model_validator(mode="after")
    def _edges(self) -> GraphSpec:
        if self.family == "edges" and not self.edges:
            raise ValueError("family 'edges' needs a non-empty edges list [[l, j], ...]")
        if self.family != "edges" and self.edges is not None:
            raise ValueError(f"family '{self.family}' builds its own edges; remove 'edges'")
        if self.edges is not None:
            for i, e in enumerate(self.edges):
                if len(e) != 2:
                    raise ValueError(f"edges[{i}] must be [sender, receiver], got {e}")
        return self


class SwitchingSpec(_Model):
    """A schedule of graphs: the paper's rule (64), a periodic dwell, or switching times."""

    rule: Literal["paper64", "periodic", "times"] = "paper64"
    graphs: list[GraphSpec]
    period: PositiveFloat | None = None
    times: list[NonNegFloat] | None = None

    @model_validator(mode="after")
    def _rule(self) -> SwitchingSpec:
        if self.rule == "paper64" and len(self.graphs) != 2:
            raise ValueError("rule paper64 (eq. 64) switches between exactly two graphs G1, G2")
        if self.rule == "periodic" and self.period is None:
            raise ValueError("rule periodic needs 'period' (dwell time of each graph, s)")
        if self.rule == "times":
            if self.times is None or len(self.times) != len(self.graphs) - 1:
                raise ValueError("rule times needs len(graphs) - 1 switching instants in 'times'")
            if any(b <= a for a, b in zip(self.times, self.times[1:], strict=False)):
                raise ValueError("switching times must increase")
        return self


class ProximitySpec(_Model):
    """An edge both ways wherever two robots are within ``range`` (scenario units)."""

    range: PositiveFloat
    weight: PositiveFloat = 1.0


class VirtualAgentSpec(_Model):
    """The virtual agent 0: eq. (19)-(20) (fixed), eq. (25) (decaying), or (52)-(53)."""

    to: Literal["all"] | list[int] = "all"
    weight: PositiveFloat = 1.0
    law: Literal["fixed", "decaying"] = "fixed"
    alpha10: PositiveFloat | None = None
    alpha20: PositiveFloat | None = None
    q10_0: float | None = None
    x20_0: float = 0.0


class ControllerSpec(_Model):
    """Control parameters. Problem 1: gamma, beta, mu (or eigenvalues); Problem 2: alpha."""

    gamma: PositiveFloat = 0.3
    beta: float = 1.0
    mu: list[float] | None = None
    eigenvalues: list[float] | None = None
    alpha: list[PositiveFloat] | None = None

    @model_validator(mode="after")
    def _mu(self) -> ControllerSpec:
        if self.mu is not None and self.eigenvalues is not None:
            raise ValueError("give either mu or eigenvalues (Remark 5), not both")
        if self.beta == 0:
            raise ValueError("beta must be nonzero (eq. 7: the sigma-process needs eta(0) != 0)")
        return self


class ReferenceSpec(_Model):
    """Desired trajectory: w1(t), w2(t) for (3), or v1d(t), v2d(t) for (59); text in t."""

    w1: str | float | None = None
    w2: str | float | None = None
    qd0: list[float] | None = None
    v1d: str | float | None = None
    v2d: str | float | None = None
    pose0: list[float] | None = None
    window: PositiveFloat | None = None


class LossSpec(_Model):
    """Message loss: independent (Bernoulli) or bursty two-state Gilbert-Elliott."""

    model: Literal["bernoulli", "gilbert_elliott"] = "bernoulli"
    p: Probability = 0.0
    p_good_to_bad: Probability = 0.0
    p_bad_to_good: Probability = 1.0
    loss_good: Probability = 0.0
    loss_bad: Probability = 1.0


class LinkDelaySpec(_Model):
    sender: int = Field(alias="from")
    receiver: int = Field(alias="to")
    delay: NonNegFloat

    model_config = ConfigDict(
        extra="forbid", frozen=True, strict=True, populate_by_name=True, allow_inf_nan=False
    )


class CommsSpec(_Model):
    """Delay (s, a whole number of control steps), per-link delays, jitter, loss."""

    delay: NonNegFloat = 0.0
    link_delays: list[LinkDelaySpec] = []
    jitter: NonNegFloat = 0.0
    loss: LossSpec | None = None


class ChecksSpec(_Model):
    """Assumption checks: a failed assumption is an error unless ``enforce`` is false."""

    enforce: bool = True


class RobotSpec(_Model):
    """Overrides of the MJCF robot's physical parameters (see models/diffdrive/README.md),
    and its wheel drive: ``velocity_servo`` (MuJoCo velocity actuators, gain ``wheel_kv``)
    or ``torque`` (a model-based torque law, feedback bandwidth ``wheel_bandwidth`` in
    rad/s; coopsim.physics.drive). A null value keeps the model's default, except that the
    torque drive needs a torque limit: ``torque_limit: null`` is an error there."""

    drive: Literal["velocity_servo", "torque"] = "velocity_servo"
    wheel_radius: PositiveFloat | None = None
    track: PositiveFloat | None = None
    mass: PositiveFloat | None = None
    torque_limit: PositiveFloat | None = None
    wheel_speed_limit: PositiveFloat | None = None
    friction: PositiveFloat | None = None
    wheel_kv: PositiveFloat | None = None
    wheel_bandwidth: PositiveFloat | None = None

    @model_validator(mode="after")
    def _drive_keys(self) -> RobotSpec:
        given = self.model_fields_set
        if self.drive == "torque" and "torque_limit" in given and self.torque_limit is None:
            raise ValueError(
                "robot.torque_limit is null, but the torque drive needs a wheel torque limit "
                "(N m) to clamp its torques (got null); remove the key for the motor's 1.4 "
                "N m, or set one: --set robot.torque_limit=1.4"
            )
        unused = {"velocity_servo": "wheel_bandwidth", "torque": "wheel_kv"}[self.drive]
        if unused in given and getattr(self, unused) is not None:
            other = "torque" if self.drive == "velocity_servo" else "velocity_servo"
            raise ValueError(
                f"robot.{unused} is a setting of the {other} drive; drive {self.drive} would "
                f"ignore it: remove it, or set --set robot.drive={other}"
            )
        return self


class PhysicsSpec(_Model):
    """Dynamic mode: physics step (s), length scale (metres per scenario unit), pose noise
    (scenario units, rad), and whether robots collide with each other (the paper's laws
    do not avoid collisions; false keeps only robot-floor contacts). ``time_scale``
    kappa >= 1 runs the controller's clock at 1/kappa of physical time in either mode
    (the same paths, kappa times slower; docs/PHYSICS.md)."""

    timestep: PositiveFloat = 0.002
    scale: PositiveFloat = 0.025
    pose_noise: NonNegFloat = 0.0
    heading_noise: NonNegFloat = 0.0
    collide_robots: bool = True
    time_scale: Annotated[float, Field(ge=1)] = 1.0


class GovernorSpec(_Model):
    """The time governor: the controller's clock s runs at ds/dt = lambda in (0, 1],
    lambda chosen each tick as the largest value that keeps every wheel-rate target within
    ``margin`` of the wheel speed limit (and, with ``accel`` in rad/s^2, every wheel-rate
    target's change per tick within accel * control_step). ``enabled`` null: on in
    dynamic mode, off in kinematic mode. ``min_lambda`` is the slowest the clock may run."""

    enabled: bool | None = None
    margin: Annotated[float, Field(gt=0, le=1)] = 0.9
    accel: PositiveFloat | None = None
    min_lambda: Annotated[float, Field(gt=0, le=1)] = 0.01


class SafetySpec(_Model):
    """The collision-avoidance safety filter (control barrier functions on a point of each
    robot, solved as a QP; docs/PHYSICS.md). ``enabled`` null: on in dynamic mode, off in
    kinematic mode. ``distance`` (m) between two robots' safety points, default from the
    robot's footprint; ``gain`` k (1/s) of dh/dt >= -k h; ``neighbourhood`` (m) the
    distance within which a pair gets a constraint (default: 4 distance); ``arena``
    [x_min, x_max, y_min, y_max] walls in scenario units, or null for none."""

    enabled: bool | None = None
    distance: PositiveFloat | None = None
    gain: PositiveFloat = 2.0
    neighbourhood: PositiveFloat | None = None
    arena: list[float] | None = None

    @model_validator(mode="after")
    def _arena(self) -> SafetySpec:
        if self.arena is not None:
            if len(self.arena) != 4 or not (
                self.arena[0] < self.arena[1] and self.arena[2] < self.arena[3]
            ):
                raise ValueError("arena must be [x_min, x_max, y_min, y_max] with min < max")
        return self


class DistributionSpec(_Model):
    """A distribution to draw a scenario value from, for random sweeps.

    ``uniform`` (low, high), ``normal`` (mean, std) or ``choice`` (values). For a
    list-valued key such as ``agents.initial_poses`` the bounds broadcast over its
    elements (a [x, y, theta] triple applies to every robot, each drawn independently).
    With ``relative: true`` the draw is added to the scenario's own value.
    """

    dist: Literal["uniform", "normal", "choice"] = "uniform"
    low: float | list[float] | None = None
    high: float | list[float] | None = None
    mean: float | list[float] | None = None
    std: NonNegFloat | list[NonNegFloat] | None = None
    values: list[Any] | None = None
    relative: bool = False

    @model_validator(mode="after")
    def _params(self) -> DistributionSpec:
        need = {"uniform": ("low", "high"), "normal": ("mean", "std"), "choice": ("values",)}
        missing = [k for k in need[self.dist] if getattr(self, k) is None]
        if missing:
            raise ValueError(f"dist {self.dist} needs {', '.join(missing)}")
        return self


class SweepSpec(_Model):
    """Declared distributions for ``coopsim sweep --random KEY``, by dotted key."""

    random: dict[str, DistributionSpec] = {}


class OutputSpec(_Model):
    dir: str | None = None
    plots: bool = True
    tolerance: PositiveFloat = 0.05
    divergence_bound: PositiveFloat = 1e6


class Scenario(_Model):
    """A whole scenario, as read from a YAML file (plus ``--set`` overrides)."""

    name: str
    description: str = ""
    problem: Literal["stationary", "tracking"] = "stationary"
    duration: PositiveFloat
    control_step: PositiveFloat = 0.01
    control_hold: Literal["zoh", "continuous"] = "zoh"
    seed: Annotated[int, Field(ge=0)] = 0
    agents: AgentsSpec
    graph: GraphSpec | None = None
    switching: SwitchingSpec | None = None
    proximity: ProximitySpec | None = None
    virtual_agent: VirtualAgentSpec | None = None
    controller: ControllerSpec = ControllerSpec()
    reference: ReferenceSpec | None = None
    comms: CommsSpec = CommsSpec()
    checks: ChecksSpec = ChecksSpec()
    robot: RobotSpec = RobotSpec()
    physics: PhysicsSpec = PhysicsSpec()
    governor: GovernorSpec = GovernorSpec()
    safety: SafetySpec = SafetySpec()
    output: OutputSpec = OutputSpec()
    sweep: SweepSpec = SweepSpec()

    @model_validator(mode="after")
    def _one_topology(self) -> Scenario:
        given = [k for k in ("graph", "switching", "proximity") if getattr(self, k) is not None]
        if len(given) != 1:
            raise ValueError(
                "give exactly one of graph (fixed), switching (schedule) or proximity "
                f"(sensing range); found {given or 'none'}"
            )
        if self.problem == "tracking" and self.reference is None:
            raise ValueError("problem 'tracking' needs a reference (w1, w2 or v1d, v2d)")
        if self.problem == "stationary" and self.reference is not None:
            raise ValueError("a reference is only used by problem 'tracking'")
        if self.proximity is not None and self.agents.model == "chained":
            raise ValueError(
                "a proximity graph needs robots' positions; chained agents have none "
                "(use graph or switching)"
            )
        return self

    @property
    def m(self) -> int:
        return self.agents.m

    @property
    def n(self) -> int:
        return self.agents.n


# --- loading -------------------------------------------------------------------------

_HINTS = {
    "extra_forbidden": "unknown key; check the spelling against docs/SCENARIOS.md",
    "missing": "this key is required",
    "float_type": "expected a number",
    "int_type": "expected an integer",
    "bool_type": "expected true or false",
    "string_type": "expected a string (quote it)",
    "list_type": "expected a list [..]",
    "greater_than": "must be positive",
    "greater_than_equal": "must not be negative",
    "less_than_equal": "is too large",
    "literal_error": "not one of the allowed values",
}


def _path(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in ("function-after", "function-before") or str(part).startswith("function"):
            continue
        else:
            out += ("." if out else "") + str(part)
    return out


def _from_validation_error(exc: ValidationError, source: str) -> ConfigError:
    lines = []
    for err in exc.errors(include_url=False):
        loc = tuple(p for p in err["loc"] if not (isinstance(p, str) and "[" in p))
        where = _path(loc) or "(scenario)"
        msg = err["msg"].removeprefix("Value error, ")
        hint = _HINTS.get(err["type"], "")
        value = err.get("input")
        shown = "" if isinstance(value, dict) or err["type"] == "missing" else f" (got {value!r})"
        lines.append(f"{where}: {msg}{shown}" + (f"; {hint}" if hint else ""))
    first = exc.errors(include_url=False)[0]
    return ConfigError(
        _path(first["loc"]),
        f"invalid scenario {source}:\n  " + "\n  ".join(lines),
    )


def parse_scenario(data: dict, source: str = "<dict>") -> Scenario:
    """Validate a plain dict (from YAML) into a :class:`Scenario` or raise ConfigError."""
    if not isinstance(data, dict):
        raise ConfigError("", f"{source}: a scenario must be a mapping of keys, got {type(data)}")
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise _from_validation_error(exc, source) from None


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader, reading 1e-3 as a number (YAML 1.1 wants 1.0e-3)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)?(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def yaml_load(text: str):
    return yaml.load(text, Loader=_Loader)


def read_yaml(path: str | Path) -> dict:
    """Read a scenario file into a dict, with a clear error for unreadable YAML."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError("", f"scenario file not found: {path}")
    try:
        data = yaml_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError("", f"{path}: not valid YAML: {exc}") from None
    return data


def apply_overrides(data: dict, sets: list[str]) -> dict:
    """Apply ``--set dotted.key=VALUE`` overrides (VALUE parsed as YAML) to a copy."""
    import copy

    out = copy.deepcopy(data)
    for item in sets:
        if "=" not in item:
            raise ConfigError("--set", f"expected dotted.key=VALUE, got {item!r}")
        key, text = item.split("=", 1)
        if "[" in key:
            raise ConfigError(
                "--set",
                f"{key!r}: list indices are not keys",
                hint="set the whole list, e.g. --set 'agents.initial_poses=[[0, 0, 0], [1, 1, 0]]'",
            )
        try:
            value = yaml_load(text)
        except yaml.YAMLError as exc:
            raise ConfigError(key, f"--set value is not valid YAML: {exc}") from None
        node = out
        parts = key.strip().split(".")
        for i, part in enumerate(parts[:-1]):
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            if not isinstance(child, dict):
                raise ConfigError(
                    ".".join(parts[: i + 1]), "is not a section; cannot set a sub-key"
                )
            node = child
        node[parts[-1]] = value
    return out


def load_scenario(path: str | Path, sets: list[str] | None = None) -> Scenario:
    """Read, override and validate a scenario file."""
    data = apply_overrides(read_yaml(path), sets or [])
    return parse_scenario(data, source=str(path))


def scenario_dict(scenario: Scenario) -> dict:
    """The resolved scenario as plain data (for summary.json and reproducibility)."""
    return scenario.model_dump(mode="json", by_alias=True, exclude_none=True)
