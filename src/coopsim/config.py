"""Scenario schema: typed, frozen, validated; YAML is only its storage.

A scenario file is loaded into :class:`Scenario` (pydantic v2, ``extra="forbid"``,
strict types). Every mistake becomes a :class:`~coopsim.errors.ConfigError` that names
the field path, the value found and a hint. Cross-field checks (node numbers in range,
delay a whole number of control steps, ...) are made by :mod:`coopsim.build`.

Agents are numbered 1..m in files (0 is the virtual agent), 0..m-1 in code.
"""

from __future__ import annotations

import difflib
import functools
import re
import types
import typing
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    model_validator,
)

from coopsim.constants import NAME_RE
from coopsim.errors import ConfigError

PositiveFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]
Probability = Annotated[float, Field(ge=0, le=1)]


class FieldError(ValueError):
    """A validator's error about one field: ``field`` is its path (``initial_poses[2]``)
    relative to the section validated; the loader appends it to the error's location."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field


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
                raise FieldError(
                    "initial_poses",
                    "initial_poses is required for unicycle agents: [[x, y, theta], ...]",
                )
            if self.n != 3:
                raise FieldError(
                    "n", "unicycle agents are chained form with n = 3; remove agents.n"
                )
            if self.initial_states is not None:
                raise FieldError(
                    "initial_states",
                    "initial_states is for chained agents; unicycles take initial_poses",
                )
            for i, p in enumerate(self.initial_poses):
                if len(p) != 3:
                    raise FieldError(f"initial_poses[{i}]", f"must be [x, y, theta], got {p}")
            if self.formation is not None:
                if len(self.formation) != len(self.initial_poses):
                    raise FieldError(
                        "formation",
                        f"formation has {len(self.formation)} offsets for "
                        f"{len(self.initial_poses)} robots; give one [px, py] per robot",
                    )
                for i, p in enumerate(self.formation):
                    if len(p) != 2:
                        raise FieldError(f"formation[{i}]", f"must be [px, py], got {p}")
        else:
            if self.initial_states is None:
                raise FieldError(
                    "initial_states",
                    "initial_states is required for chained agents: [[q1..qn], ...]",
                )
            if self.initial_poses is not None or self.formation is not None:
                wrong = "initial_poses" if self.initial_poses is not None else "formation"
                raise FieldError(wrong, "initial_poses/formation are for unicycle agents")
            for i, s in enumerate(self.initial_states):
                if len(s) != self.n:
                    raise FieldError(f"initial_states[{i}]", f"has {len(s)} entries; n = {self.n}")
        return self

    @property
    def m(self) -> int:
        rows = self.initial_poses if self.model == "unicycle" else self.initial_states
        return len(rows)


class GraphSpec(_Model):
    """A weighted digraph among the agents. Edge [l, j]: agent l's state reaches agent j."""

    family: Literal["edges", "path", "cycle", "complete", "star"] = "edges"
    # None: an edge list as given (one-way edges), a named family undirected; false: every
    # edge also the other way (same weight); true: as given / the family's directed form
    directed: bool | None = None
    edges: list[list[int]] | None = None
    weights: PositiveFloat | list[PositiveFloat] = 1.0
    center: int = 1

    @model_validator(mode="after")
    def _edges(self) -> GraphSpec:
        if self.family == "edges" and not self.edges:
            raise FieldError("edges", "family 'edges' needs a non-empty edges list [[l, j], ...]")
        if self.family != "edges" and self.edges is not None:
            raise FieldError(
                "edges", f"family '{self.family}' builds its own edges; remove 'edges'"
            )
        if self.edges is not None:
            for i, e in enumerate(self.edges):
                if len(e) != 2:
                    raise FieldError(f"edges[{i}]", f"must be [sender, receiver], got {e}")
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
            raise FieldError(
                "graphs", "rule paper64 (eq. 64) switches between exactly two graphs G1, G2"
            )
        if self.rule == "periodic" and self.period is None:
            raise FieldError("period", "rule periodic needs 'period' (dwell time of each graph, s)")
        if self.rule == "times":
            if self.times is None or len(self.times) != len(self.graphs) - 1:
                raise FieldError(
                    "times", "rule times needs len(graphs) - 1 switching instants in 'times'"
                )
            if any(b <= a for a, b in zip(self.times, self.times[1:], strict=False)):
                raise FieldError("times", "switching times must increase")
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
    """Control parameters. Problem 1: gamma, beta, mu (or eigenvalues); Problem 2: alpha.
    ``custom``: ``package.module:Class``, a controller of the user's own in place of the
    paper's law (coopsim.control.user; no theorem is claimed for it)."""

    gamma: PositiveFloat = 0.3
    beta: float = 1.0
    mu: list[float] | None = None
    eigenvalues: list[float] | None = None
    alpha: list[PositiveFloat] | None = None
    custom: str | None = None

    @model_validator(mode="after")
    def _mu(self) -> ControllerSpec:
        if self.mu is not None and self.eigenvalues is not None:
            raise FieldError("eigenvalues", "give either mu or eigenvalues (Remark 5), not both")
        if self.beta == 0:
            raise FieldError(
                "beta", "beta must be nonzero (eq. 7: the sigma-process needs eta(0) != 0)"
            )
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

    @model_validator(mode="after")
    def _one_model(self) -> LossSpec:
        """A field of the other model, set to anything but its default, would be ignored."""
        for name in LOSS_FIELDS[self.other_model]:
            if getattr(self, name) != type(self).model_fields[name].default:
                raise FieldError(
                    name,
                    f"{name} belongs to the {self.other_model} model, not {self.model}; "
                    f"remove it (or set model: {self.other_model})",
                )
        return self

    @property
    def other_model(self) -> str:
        return "gilbert_elliott" if self.model == "bernoulli" else "bernoulli"


LOSS_FIELDS = {  # the fields each loss model reads (besides ``model``)
    "bernoulli": ("p",),
    "gilbert_elliott": ("p_good_to_bad", "p_bad_to_good", "loss_good", "loss_bad"),
}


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
    scale: PositiveFloat = 0.1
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
    robot, solved as a QP; docs/PHYSICS.md). ``enabled`` null: on in dynamic mode when
    robots can collide (physics.collide_robots), off otherwise. ``distance`` (m) between
    two robots' safety points, default from the robot's footprint; ``gain`` k (1/s) of
    dh/dt >= -k h; ``neighbourhood`` (m) the distance within which a pair gets a
    constraint (default: 4 distance); ``arena`` [x_min, x_max, y_min, y_max] walls in
    scenario units, or null for none."""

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
            raise FieldError(missing[0], f"dist {self.dist} needs {', '.join(missing)}")
        return self


class SweepSpec(_Model):
    """Declared distributions for ``coopsim sweep --random KEY``, by dotted key."""

    random: dict[str, DistributionSpec] = {}


class RewardSpec(_Model):
    """Weights of the RL environments' reward terms (docs/ENVS.md; each >= 0). null: the
    term's default where it applies, 0 where not; a nonzero weight on a term that does not
    apply (tracking without a reference, collision without robots, safety without the
    safety filter) is an error."""

    formation: NonNegFloat | None = None
    tracking: NonNegFloat | None = None
    effort: NonNegFloat | None = None
    collision: NonNegFloat | None = None
    safety: NonNegFloat | None = None
    termination: NonNegFloat | None = None


class EnvSpec(_Model):
    """The RL environments' settings (coopsim.envs): the reward's weights."""

    reward: RewardSpec = RewardSpec()


class OutputSpec(_Model):
    """Output options. ``dir``: the output folder of ``run`` and the base of compare,
    sweep and delay-margin outputs (``<dir>/compare``, ...), instead of renders/<name>;
    ``--out`` takes precedence."""

    dir: str | None = None
    plots: bool = True
    tolerance: PositiveFloat = 0.05
    divergence_bound: PositiveFloat = 1e6

    @model_validator(mode="after")
    def _dir(self) -> OutputSpec:
        if self.dir is not None and (not self.dir.strip() or "\x00" in self.dir):
            raise FieldError("dir", "must be a folder path (not empty, no NUL character)")
        return self


# --- faults (docs/FAULTS.md; compiled by coopsim.faults) --------------------------------

ROBOT_FAULTS = ("stop", "wheel_stuck", "wheel_zero_torque", "torque_limit", "friction")
NETWORK_FAULTS = ("leave", "rejoin", "link_down", "link_up", "delay_spike", "loss_burst")
SENSOR_FAULTS = ("pose_noise", "heading_noise", "pose_bias", "heading_bias")
FAULT_KINDS = ROBOT_FAULTS + NETWORK_FAULTS + SENSOR_FAULTS
# what each kind needs: robots, links, a wheel, a value; "optional" or False otherwise
_FAULT_NEEDS = {
    "stop": ("robots",),
    "wheel_stuck": ("robots", "wheel"),
    "wheel_zero_torque": ("robots", "wheel"),
    "torque_limit": ("robots", "value"),
    "friction": ("robots", "value"),
    "leave": ("robots",),
    "rejoin": ("robots",),
    "link_down": ("links",),
    "link_up": ("links",),
    "delay_spike": ("value",),
    "loss_burst": ("value",),
    "pose_noise": ("robots", "value"),
    "heading_noise": ("robots", "value"),
    "pose_bias": ("robots", "value"),
    "heading_bias": ("robots", "value"),
}
_FAULT_VALUE = {  # the value's meaning, for messages
    "torque_limit": "the wheel torque limit, N m (> 0)",
    "friction": "the tyres' sliding friction coefficient (> 0)",
    "delay_spike": "the extra delay, s (> 0, whole control steps)",
    "loss_burst": "the probability that a message is lost, in (0, 1]",
    "pose_noise": "the std of the position noise, scenario units (> 0)",
    "heading_noise": "the std of the heading noise, rad (> 0)",
    "pose_bias": "the position bias [bx, by], scenario units",
    "heading_bias": "the heading bias, rad",
}
INSTANT_FAULTS = ("rejoin", "link_up")  # they end an earlier leave / link_down


class FaultSpec(_Model):
    """One timed fault: ``kind`` from ``at`` s (physical time) until ``until`` s (or the
    end of the run), for ``robots`` [1..m] or ``links`` [[sender, receiver], ...] (file
    numbering, 0 = the virtual agent); ``wheel`` left|right for a wheel fault (and,
    optionally, a torque limit); ``value`` where the kind needs one (docs/FAULTS.md)."""

    kind: Literal[FAULT_KINDS]  # type: ignore[valid-type]
    at: NonNegFloat
    until: PositiveFloat | None = None
    robots: list[int] = []
    links: list[list[int]] = []
    wheel: Literal["left", "right"] | None = None
    value: float | list[float] | None = None

    @model_validator(mode="after")
    def _fields(self) -> FaultSpec:
        kind, needs = self.kind, _FAULT_NEEDS[self.kind]
        if self.until is not None and self.until <= self.at:
            raise FieldError(
                "until", f"must be after at = {self.at:g} s (an interval [at, until)), "
                f"got {self.until:g} s; remove until for a fault that lasts to the end"
            )  # fmt: skip
        if kind in INSTANT_FAULTS and self.until is not None:
            ended = "leave" if kind == "rejoin" else "link_down"
            raise FieldError(
                "until", f"{kind} is an instant (it ends an earlier {ended}); remove until"
            )
        if "robots" in needs and not self.robots:
            raise FieldError("robots", f"{kind} needs the robots it hits: robots: [1, ...]")
        if "links" in needs and not self.links:
            raise FieldError("links", f"{kind} needs links: [[sender, receiver], ...]")
        if self.links and "robots" in needs:
            raise FieldError("links", f"{kind} hits robots, not links; remove links")
        if self.robots and "links" in needs:
            raise FieldError("robots", f"{kind} hits links, not robots; remove robots")
        if self.robots and self.links:
            raise FieldError("links", f"give robots or links for {kind}, not both")
        for i, e in enumerate(self.links):
            if len(e) != 2:
                raise FieldError(f"links[{i}]", f"must be [sender, receiver], got {e}")
        if self.wheel is None and "wheel" in needs:
            raise FieldError("wheel", f"{kind} needs the wheel: left or right")
        if self.wheel is not None and "wheel" not in needs and kind != "torque_limit":
            raise FieldError("wheel", f"{kind} is not a wheel fault; remove wheel")
        if "value" not in needs:
            if self.value is not None:
                raise FieldError("value", f"{kind} takes no value; remove it")
            return self
        if self.value is None:
            raise FieldError("value", f"{kind} needs a value: {_FAULT_VALUE[kind]}")
        pair = kind == "pose_bias"
        if pair != isinstance(self.value, list) or (pair and len(self.value) != 2):
            raise FieldError("value", f"{kind}'s value is {_FAULT_VALUE[kind]}")
        if kind in ("torque_limit", "friction", "delay_spike", "pose_noise", "heading_noise"):
            if not self.value > 0:
                raise FieldError("value", f"must be positive: {_FAULT_VALUE[kind]}")
        if kind == "loss_burst" and not 0 < self.value <= 1:
            raise FieldError("value", f"must be {_FAULT_VALUE[kind]}")
        return self


MAX_AGENT_TICKS = 5 * 10**7  # control ticks x agents of one run: a record of ~4 GB
MAX_HELD_AGENT_TICKS = 5 * 10**6  # ticks x agents of messages a delay keeps in flight

NAME_RULE = (
    "a slug of letters, digits, '_', '.' and '-', not starting with a dot, at most 100 "
    "characters (it names the output folder renders/<name>)"
)


def check_name(name: str) -> str:
    """``name`` if it is a slug (:data:`NAME_RULE`), else ValueError saying what is allowed."""
    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        raise ValueError(f"must be {NAME_RULE}")
    return name


class Scenario(_Model):
    """A whole scenario, as read from a YAML file (plus ``--set`` overrides)."""

    name: Annotated[str, AfterValidator(check_name)]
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
    env: EnvSpec = EnvSpec()
    output: OutputSpec = OutputSpec()
    faults: list[FaultSpec] = []
    sweep: SweepSpec = SweepSpec()

    @model_validator(mode="after")
    def _one_topology(self) -> Scenario:
        ticks = self.duration * self.physics.time_scale / self.control_step
        if ticks * self.m > MAX_AGENT_TICKS:
            raise FieldError(
                "duration",
                f"duration * physics.time_scale / control_step = {ticks:.3g} control ticks "
                f"of {self.m} agents; at most {MAX_AGENT_TICKS:.0e} agent-ticks (the record "
                "keeps every tick in memory, ~80 bytes an agent-tick): shorten the run or "
                "lengthen control_step",
            )
        c = self.comms
        delays = [("comms.delay", c.delay)] + [
            (f"comms.link_delays[{i}].delay", ld.delay) for i, ld in enumerate(c.link_delays)
        ]
        field, longest = max(delays, key=lambda item: item[1])
        held = (longest + c.jitter) / self.control_step  # ticks of messages the comms keep
        if held * self.m > MAX_HELD_AGENT_TICKS:
            raise FieldError(
                field,
                f"a delay (plus jitter) of {longest + c.jitter:.3g} s is {held:.3g} control "
                f"ticks of messages to keep for {self.m} agents; at most "
                f"{MAX_HELD_AGENT_TICKS:.0e} agent-ticks (a delay longer than the run means no "
                "message ever arrives)",
            )
        given = [k for k in ("graph", "switching", "proximity") if getattr(self, k) is not None]
        if len(given) != 1:
            raise FieldError(
                given[-1] if given else "graph",
                "give exactly one of graph (fixed), switching (schedule) or proximity "
                f"(sensing range); found {given or 'none'}",
            )
        if self.problem == "tracking" and self.reference is None:
            raise FieldError(
                "reference", "problem 'tracking' needs a reference (w1, w2 or v1d, v2d)"
            )
        if self.problem == "stationary" and self.reference is not None:
            raise FieldError("reference", "a reference is only used by problem 'tracking'")
        if self.proximity is not None and self.agents.model == "chained":
            raise FieldError(
                "proximity",
                "a proximity graph needs robots' positions; chained agents have none "
                "(use graph or switching)",
            )
        return self

    @property
    def m(self) -> int:
        return self.agents.m

    @property
    def n(self) -> int:
        return self.agents.n


# The units of the scenario's numeric keys (those that have one), for axis labels.
UNITS = {
    "duration": "s",
    "control_step": "s",
    "switching.period": "s",
    "proximity.range": "scenario units",
    "controller.gamma": "1/s",
    "reference.window": "s",
    "comms.delay": "s",
    "comms.jitter": "s",
    "robot.wheel_radius": "m",
    "robot.track": "m",
    "robot.mass": "kg",
    "robot.torque_limit": "N m",
    "robot.wheel_speed_limit": "rad/s",
    "robot.wheel_kv": "N m s/rad",
    "physics.timestep": "s",
    "physics.scale": "m per scenario unit",
    "physics.pose_noise": "scenario units",
    "physics.heading_noise": "rad",
    "governor.accel": "rad/s^2",
    "safety.distance": "m",
    "safety.gain": "1/s",
    "safety.neighbourhood": "m",
    "output.divergence_bound": "scenario units",
}


def key_label(key: str) -> str:
    """A dotted key with its unit, for an axis: ``comms.delay (s)``."""
    unit = UNITS.get(key)
    return f"{key} ({unit})" if unit else key


# --- loading -------------------------------------------------------------------------

MAX_FILE_BYTES = 1_000_000  # a scenario file (or a --set value) larger than this is refused
MAX_ALIAS_VALUES = 10_000  # YAML values that aliases may add by their expansion, in all
MAX_DEPTH = 64  # nesting levels of a YAML document (a scenario needs about 6)

_HINTS = {
    "extra_forbidden": "unknown key",
    "missing": "this key is required",
    "float_type": "expected a number",
    "int_type": "expected an integer",
    "bool_type": "expected true or false",
    "string_type": "expected a string (quote it)",
    "list_type": "expected a list [..]",
    "model_type": "expected a section {key: value, ...}",
    "dict_type": "expected a mapping {key: value, ...}",
    "greater_than": "must be positive",
    "greater_than_equal": "must not be negative",
    "less_than_equal": "is too large",
    "literal_error": "not one of the allowed values",
}


# --- dotted keys against the schema ---------------------------------------------------


def _models_in(annotation) -> list[type[BaseModel]]:
    """BaseModel classes inside an annotation (through Optional, unions, Annotated)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    origin = typing.get_origin(annotation)
    if origin in (list, dict, tuple, set):
        return []
    out = []
    if origin in (typing.Union, types.UnionType, typing.Annotated):
        for arg in typing.get_args(annotation):
            out += _models_in(arg)
    return out


def _is_mapping(annotation) -> bool:
    if typing.get_origin(annotation) is dict:
        return True
    return any(_is_mapping(a) for a in typing.get_args(annotation))


def _list_items(annotation) -> list:
    """The item annotations of the list types inside ``annotation``."""
    if typing.get_origin(annotation) is list:
        return list(typing.get_args(annotation)[:1])
    return [i for a in typing.get_args(annotation) for i in _list_items(a)]


def _field(model: type[BaseModel], key: str):
    for name, f in model.model_fields.items():
        if key in (name, f.alias):
            return f
    return None


@functools.lru_cache(maxsize=1)
def schema_keys() -> dict[str, str]:
    """Every dotted key of :class:`Scenario`: {key: "section" | "mapping" | "value"}
    (sections inside lists, such as switching.graphs[i], are not walked)."""
    out: dict[str, str] = {}

    def walk(model: type[BaseModel], prefix: str) -> None:
        for name, f in model.model_fields.items():
            key = prefix + (f.alias or name)
            subs = _models_in(f.annotation)
            out[key] = "section" if subs else "mapping" if _is_mapping(f.annotation) else "value"
            for sub in subs:
                walk(sub, key + ".")

    walk(Scenario, "")
    return out


def _sections_at(loc: tuple) -> list[type[BaseModel]]:
    """The schema sections an error location ``loc`` (pydantic's, or a --set key's parts)
    lies in: [Scenario] for (), [ControllerSpec] for ("controller",), ..."""
    annotations: list = [Scenario]
    for part in loc:
        nxt: list = []
        for a in annotations:
            if isinstance(part, int):
                nxt += _list_items(a)
            else:
                for model in _models_in(a):
                    f = _field(model, str(part))
                    if f is not None:
                        nxt.append(f.annotation)
        annotations = nxt
    return [m for a in annotations for m in _models_in(a)]


def did_you_mean(loc: tuple) -> str:
    """A hint for the unknown key at ``loc``: close spellings in its section, and the
    same (or a close) name in other sections (``gamma`` -> ``controller.gamma``)."""
    name = str(loc[-1])
    prefix = _path(loc[:-1])
    siblings = [f.alias or n for m in _sections_at(loc[:-1]) for n, f in m.model_fields.items()]
    found = [
        (f"{prefix}." if prefix else "") + c
        for c in difflib.get_close_matches(name, siblings, n=2, cutoff=0.7)
    ]
    keys = schema_keys()
    last = {k: k.rsplit(".", 1)[-1] for k in keys}
    found += [k for k, tail in last.items() if tail == name]
    found += [
        k
        for k, tail in last.items()
        if tail in difflib.get_close_matches(name, set(last.values()), n=3, cutoff=0.8)
    ]
    seen = [k for i, k in enumerate(found) if k not in found[:i] and k != _path(loc)]
    if seen:
        return f"did you mean {' or '.join(seen[:3])}?"
    return "check the spelling against docs/SCENARIOS.md"


def _path(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part in ("function-after", "function-before") or str(part).startswith("function"):
            continue
        elif isinstance(part, str) and re.fullmatch(r"[A-Za-z0-9_-]+", part):
            out += ("." if out else "") + part
        else:  # an odd key (spaces, control characters, not a string): shown quoted
            out += f"[{str(part)!r}]"
    return out


def _with_field(err: dict) -> dict:
    """A pydantic error whose validator raised FieldError, located at that field."""
    cause = (err.get("ctx") or {}).get("error")
    if not isinstance(cause, FieldError):
        return err
    parts = [
        int(p[1:-1]) if p[0] == "[" else p for p in re.findall(r"\[\d+\]|[^.\[\]]+", cause.field)
    ]
    return {**err, "loc": (*err["loc"], *parts)}


def _from_validation_error(exc: ValidationError, source: str) -> ConfigError:
    lines = []
    errors = [_with_field(e) for e in exc.errors(include_url=False)]
    for err in errors:
        loc = tuple(p for p in err["loc"] if not (isinstance(p, str) and "[" in p))
        where = _path(loc) or "(scenario)"
        msg = err["msg"].removeprefix("Value error, ")
        hint = _HINTS.get(err["type"], "")
        if err["type"] == "extra_forbidden" and loc:
            hint += "; " + did_you_mean(loc)
        value = err.get("input")
        shown = "" if isinstance(value, dict) or err["type"] == "missing" else f" (got {value!r})"
        if len(shown) > 200:
            shown = shown[:196] + "...)"
        lines.append(f"{where}: {msg}{shown}" + (f"; {hint}" if hint else ""))
    first = errors[0]
    return ConfigError(
        _path(first["loc"]),
        f"invalid scenario {source}:\n  " + "\n  ".join(lines),
    )


def parse_scenario(data: dict, source: str = "<dict>") -> Scenario:
    """Validate a plain dict (from YAML) into a :class:`Scenario` or raise ConfigError."""
    if not isinstance(data, dict):
        raise ConfigError(
            "", f"{source}: a scenario must be a mapping of keys, got {type(data).__name__}"
        )
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise _from_validation_error(exc, source) from None


# --- YAML -----------------------------------------------------------------------------


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader, reading 1e-3 as a number (YAML 1.1 wants 1.0e-3)."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)?(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def yaml_load(text: str, where: str = "YAML"):
    """Parse YAML text (safe tags only; 1e-3 is a number) into plain data.

    Hostile input is refused before any value is built, with a ConfigError naming
    ``where``: text over MAX_FILE_BYTES, nesting deeper than MAX_DEPTH, an alias that
    contains itself, and aliases that would expand to more than MAX_ALIAS_VALUES values
    (nine levels of nine aliases make 9^9 values from 1 KB of text: an "alias bomb").
    yaml.YAMLError is left to the caller, which knows what the text was.
    """
    if len(text) > MAX_FILE_BYTES:
        raise ConfigError(
            where, f"{len(text)} characters of YAML; at most {MAX_FILE_BYTES} are read"
        )
    loader = _Loader(text)
    try:
        try:
            node = loader.get_single_node()
        except RecursionError:
            raise ConfigError(
                where, f"YAML nested too deeply (a scenario needs about 6 of {MAX_DEPTH} levels)"
            ) from None
        if node is None:
            return None
        _check_nodes(node, where)
        return loader.construct_document(node)
    finally:
        loader.dispose()


def _children(node) -> list:
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    if isinstance(node, yaml.MappingNode):
        return [n for pair in node.value for n in pair]
    return []


def _check_nodes(root, where: str) -> None:
    """Depth, recursion and alias expansion of a composed YAML node graph (iterative DFS;
    an alias is the same node object reached twice)."""
    size: dict[int, int] = {}  # node id -> values in its expanded subtree
    open_: set[int] = set()  # nodes on the current DFS path
    distinct = 0
    stack = [(root, 0, False)]
    while stack:
        node, depth, finished = stack.pop()
        key = id(node)
        if finished:
            open_.discard(key)
            size[key] = 1 + sum(size[id(c)] for c in _children(node))
            continue
        if key in size:
            continue
        if key in open_:
            raise ConfigError(
                where, "a YAML alias refers to a node that contains it (a recursive structure)"
            )
        if depth > MAX_DEPTH:
            raise ConfigError(
                where, f"YAML nested deeper than {MAX_DEPTH} levels (a scenario needs about 6)"
            )
        distinct += 1
        open_.add(key)
        stack.append((node, depth, True))
        stack.extend((c, depth + 1, False) for c in _children(node) if id(c) not in size)
    added = size[id(root)] - distinct
    if added > MAX_ALIAS_VALUES:
        raise ConfigError(
            where,
            f"YAML aliases (*name) expand to {size[id(root)]} values from {distinct} written "
            f"ones; at most {MAX_ALIAS_VALUES} may come from aliases (an alias bomb?)",
            hint="write the values out instead of repeating aliases",
        )


def read_yaml(path: str | Path) -> dict:
    """Read a scenario file into a dict: a clear ConfigError for a missing, unreadable,
    oversized (over MAX_FILE_BYTES) or non-UTF-8 file, bad YAML, or YAML that is not a
    mapping."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError("", f"scenario file not found: {path}")
    try:
        with path.open("rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError("", f"cannot read {path}: {exc.strerror or exc}") from None
    if len(raw) > MAX_FILE_BYTES:
        size = max(path.stat().st_size, len(raw))
        raise ConfigError(
            "",
            f"{path} is {size} bytes; a scenario file may be at most {MAX_FILE_BYTES} bytes (1 MB)",
        )
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        where = f"{exc.reason} at byte {exc.start}"
        raise ConfigError("", f"{path}: not UTF-8 text ({where})") from None
    try:
        data = yaml_load(text, str(path))
    except yaml.YAMLError as exc:
        raise ConfigError("", f"{path}: not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(
            "",
            f"{path}: a scenario must be a mapping of keys (name: ..., duration: ...), "
            f"got {type(data).__name__}",
        )
    return data


_IMMUTABLE = (str, int, float, bool, type(None))


def _copy_data(x):
    """A deep copy of plain data (what YAML and model_dump give: dicts, lists, tuples,
    sets and scalars) several times faster than copy.deepcopy, which a sweep pays per run;
    anything else goes to copy.deepcopy. Shared sub-objects (YAML aliases) come out as
    separate copies."""
    if isinstance(x, _IMMUTABLE):
        return x
    if type(x) is dict:
        return {k: _copy_data(v) for k, v in x.items()}
    if type(x) is list:
        return [_copy_data(v) for v in x]
    if type(x) is tuple:
        return tuple(_copy_data(v) for v in x)
    import copy

    return copy.deepcopy(x)


@functools.lru_cache(maxsize=4096)
def _parsed(text: str, where: str):
    return yaml_load(text, where)


def _set_value(text: str, where: str):
    """yaml_load of one ``--set`` value, each text parsed once (a sweep sets the same few
    values on thousands of runs, and PyYAML takes ~0.1 ms a value): a scalar is shared,
    a list or mapping copied (the caller may change it)."""
    value = _parsed(text, where)
    return _copy_data(value) if isinstance(value, list | dict) else value


def apply_overrides(data: dict, sets: list[str]) -> dict:
    """Apply ``--set dotted.key=VALUE`` overrides (VALUE parsed as YAML) to a copy."""
    if not isinstance(data, dict):
        raise ConfigError("", f"a scenario must be a mapping of keys, got {type(data).__name__}")
    out = _copy_data(data)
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
        parts = key.strip().split(".")
        if not all(p.strip() for p in parts):
            raise ConfigError(
                "--set", f"{key!r} is not a dotted key", hint="e.g. --set controller.gamma=0.2"
            )
        parts = [p.strip() for p in parts]
        try:
            value = _set_value(text, f"--set {key}")
        except yaml.YAMLError as exc:
            raise ConfigError(key, f"--set value is not valid YAML: {exc}") from None
        node = out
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
    """The resolved scenario as plain data (for summary.json and reproducibility): every
    field with its value, except unset optional ones and the other loss model's fields."""
    out = scenario.model_dump(mode="json", by_alias=True, exclude_none=True)
    loss = scenario.comms.loss
    if loss is not None:
        for name in LOSS_FIELDS[loss.other_model]:
            out["comms"]["loss"].pop(name, None)
    return out
