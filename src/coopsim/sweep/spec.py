"""What a sweep runs: grid axes (``--param``), random draws (``--random``), the run plan.

    --param comms.delay=0:0.5:0.01       a range start:stop:step (decimal arithmetic)
    --param controller.gamma=0.1,0.2,0.3 a list; items are YAML ([..] and {..} may nest)
    --random initial_poses               a distribution declared in the scenario's
                                         sweep.random (short keys resolve uniquely)
    --random controller.gamma=uniform(0.1,0.3)   or normal(mean,std), choice(a,b,..),
                                         uniform(lo,hi,relative), {dist: .., ..}

A range's values are ``start + k*step`` for k = 0..K, computed in decimal from the text
as typed (no float accumulation: 0:0.3:0.1 gives 0.3, not 0.30000000000000004); the
stop is inclusive to within half a step: K = ceil((stop - start)/step - 1/2), so the last
value is less than half a step past stop (0:0.5:0.1 ends at 0.5, 0:0.44:0.1 at 0.4).

The plan is the cartesian product of the axes (the first ``--param`` varies slowest)
times ``samples`` random draws: run index = grid_index * samples + sample. Sample s draws
from ``default_rng(SeedSequence(seed, spawn_key=(s,)))``, which is
``SeedSequence(seed).spawn(samples)[s]``: any run is reproducible alone, and every grid
point sees the same draws (common random numbers, so differences across the grid are
not masked by different initial conditions). Each run's values are written as
``--set`` strings whose text YAML reads back to the same value (floats by repr).
"""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass
from decimal import ROUND_CEILING, Decimal, InvalidOperation
from typing import Any

import numpy as np
import yaml
from pydantic import ValidationError

from coopsim.config import DistributionSpec, did_you_mean, schema_keys, yaml_load
from coopsim.errors import ConfigError

MAX_AXIS = 100_000


@dataclass(frozen=True)
class Axis:
    """One grid dimension: a dotted scenario key and its values, in order."""

    key: str
    values: tuple
    spec: str  # the --param text as given


@dataclass(frozen=True)
class RandomKey:
    """A dotted key drawn from a distribution for each sample."""

    key: str
    dist: DistributionSpec
    spec: str  # the --random text as given


@dataclass(frozen=True)
class Run:
    index: int
    values: dict  # swept key -> value (grid keys, then random keys)
    sets: tuple[str, ...]  # "key=VALUE" for each swept key, VALUE round-trips through YAML


@dataclass(frozen=True)
class Plan:
    axes: tuple[Axis, ...] = ()
    randoms: tuple[RandomKey, ...] = ()
    samples: int = 1
    seed: int = 0

    @property
    def keys(self) -> list[str]:
        return [a.key for a in self.axes] + [r.key for r in self.randoms]

    @property
    def grid_size(self) -> int:
        return math.prod(len(a.values) for a in self.axes)

    def __len__(self) -> int:
        return self.grid_size * self.samples

    def definition(self) -> dict:
        """The plan as plain data (stored in sweep.json, compared on --resume)."""
        return {
            "params": [a.spec for a in self.axes],
            "random": {r.key: r.dist.model_dump(exclude_none=True) for r in self.randoms},
            "samples": self.samples,
            "seed": self.seed,
            "runs": len(self),
        }


# --- YAML text that reads back exactly --------------------------------------------------


def yaml_text(value: Any) -> str:
    """``value`` as YAML flow text that ``yaml.safe_load`` reads back to the same value.

    Floats are written by repr (shortest exact); PyYAML's YAML 1.1 resolver needs a dot
    in a float, so ``1e-05`` is written ``1.0e-05``. Lists are written in flow style.
    """
    if isinstance(value, bool | np.bool_):
        return "true" if value else "false"
    if value is None:
        return "null"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        return _float_text(float(value))
    if isinstance(value, str):
        return yaml.safe_dump([value], default_flow_style=True, width=1 << 30).strip()[1:-1]
    if isinstance(value, list | tuple | np.ndarray):
        return "[" + ", ".join(yaml_text(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{yaml_text(k)}: {yaml_text(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"cannot write {type(value).__name__} as a --set value")


def _float_text(x: float) -> str:
    if math.isnan(x):
        return ".nan"
    if math.isinf(x):
        return ".inf" if x > 0 else "-.inf"
    r = repr(x)
    if "e" in r and "." not in r:
        mant, exp = r.split("e")
        r = f"{mant}.0e{exp}"
    return r


def set_string(key: str, value: Any) -> str:
    return f"{key}={yaml_text(value)}"


# --- dotted keys against the schema -----------------------------------------------------


def resolve_key(key: str, where: str) -> str:
    """A dotted scenario key, checked against the schema; a key without dots may name a
    field by its last part when that is unique (``gamma`` -> ``controller.gamma``)."""
    keys = schema_keys()
    key = key.strip()
    if key in keys:
        return key
    parts = key.split(".")
    for i in range(1, len(parts)):
        head = ".".join(parts[:i])
        if keys.get(head) == "mapping":
            return key
        if keys.get(head) == "value":
            raise ConfigError(where, f"{head} is a value, not a section; cannot set {key}")
    if len(parts) == 1:
        found = [k for k in keys if k.endswith("." + key)]
        if len(found) == 1:
            return found[0]
        if found:
            raise ConfigError(
                where, f"key {key!r} is ambiguous", hint="use one of " + ", ".join(found)
            )
    raise ConfigError(where, f"unknown scenario key {key!r}", hint=did_you_mean(tuple(parts)))


# --- --param ----------------------------------------------------------------------------


def _split_top(text: str, sep: str) -> list[str]:
    """Split at ``sep`` outside brackets, braces and quotes."""
    parts, depth, quote, cur = [], 0, "", ""
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth -= 1
        elif ch == sep and depth == 0:
            parts.append(cur)
            cur = ""
            continue
        cur += ch
    parts.append(cur)
    return parts


def _number(text: str, where: str, what: str) -> Decimal:
    try:
        d = Decimal(text.strip())
    except InvalidOperation:
        raise ConfigError(where, f"range {what} {text.strip()!r} is not a number") from None
    if not d.is_finite():
        raise ConfigError(where, f"range {what} must be finite", value=text.strip())
    return d


def _range(spec: str, where: str) -> list:
    parts = spec.split(":")
    if len(parts) != 3 or not all(p.strip() for p in parts):
        raise ConfigError(
            where,
            f"a range is start:stop:step with three numbers, got {spec!r}",
            hint="e.g. 0:0.5:0.01",
        )
    start, stop, step = (
        _number(p, where, w) for p, w in zip(parts, ("start", "stop", "step"), strict=True)
    )
    if step == 0:
        raise ConfigError(where, "range step is zero", hint="give a nonzero step, e.g. 0:0.5:0.01")
    span = (stop - start) / step
    if span < 0:
        raise ConfigError(
            where,
            f"empty range: step {step} goes away from stop {stop}",
            hint="flip the step's sign",
        )
    count = int((span - Decimal("0.5")).to_integral_value(ROUND_CEILING)) + 1
    if count > MAX_AXIS:
        raise ConfigError(where, f"range has {count} values; at most {MAX_AXIS} per --param")
    ints = all(re.fullmatch(r"\s*[-+]?\d+\s*", p) for p in parts)
    values = [start + k * step for k in range(count)]
    return [int(v) for v in values] if ints else [float(v) for v in values]


def _item(text: str, where: str):
    text = text.strip()
    if not text:
        raise ConfigError(
            where, "empty item in the value list", hint="items are separated by commas"
        )
    try:
        return yaml_load(text, where)  # reads 1e-3 as a number, as --set does
    except yaml.YAMLError as exc:
        raise ConfigError(where, f"item {text!r} is not valid YAML: {exc}") from None


def parse_param(text: str) -> Axis:
    """``--param dotted.key=SPEC`` into an :class:`Axis` (ConfigError naming the --param)."""
    where = f"--param {text}"
    key, sep, spec = text.partition("=")
    if not sep or not key.strip() or not spec.strip():
        raise ConfigError(
            where,
            "expected dotted.key=start:stop:step or dotted.key=v1,v2,...",
            hint="e.g. comms.delay=0:0.5:0.01",
        )
    key = resolve_key(key, where)
    if len(_split_top(spec, ":")) > 1:
        values = _range(spec, where)
    else:
        values = [_item(s, where) for s in _split_top(spec, ",")]
    return Axis(key, tuple(values), text)


# --- --random ---------------------------------------------------------------------------

_CALL = re.compile(r"^\s*(uniform|normal|choice)\s*\((.*)\)\s*$", re.S)


def parse_random(text: str, declared: dict[str, DistributionSpec]) -> RandomKey:
    """``--random KEY`` (declared in the scenario) or ``--random KEY=DIST``."""
    where = f"--random {text}"
    key, sep, spec = text.partition("=")
    key = key.strip()
    if not sep:
        return RandomKey(*_declared(key, declared, where), text)
    key = resolve_key(key, where)
    m = _CALL.match(spec)
    try:
        if m:
            args = yaml_load("[" + m.group(2) + "]", where)
            data = _call_args(m.group(1), args, where)
        else:
            data = yaml_load(spec, where)
            if not isinstance(data, dict):
                raise ConfigError(
                    where,
                    "expected uniform(lo,hi), normal(mean,std), choice(a,b,..) or {dist: .., ..}",
                    value=spec,
                )
        dist = DistributionSpec.model_validate(data)
    except yaml.YAMLError as exc:
        raise ConfigError(where, f"not valid YAML: {exc}") from None
    except ValidationError as exc:
        msgs = "; ".join(
            e["msg"].removeprefix("Value error, ") for e in exc.errors(include_url=False)
        )
        raise ConfigError(where, msgs) from None
    _check_dist(dist, where)
    return RandomKey(key, dist, text)


def _declared(key, declared, where) -> tuple[str, DistributionSpec]:
    if key in declared:
        return key, declared[key]
    found = [k for k in declared if k.endswith("." + key)]
    if len(found) == 1:
        return found[0], declared[found[0]]
    have = ", ".join(declared) or "none"
    raise ConfigError(
        where,
        f"no distribution for {key!r} in the scenario's sweep.random (declared: {have})",
        hint="declare it under sweep.random, or give one: KEY=uniform(lo,hi)",
    )


def _call_args(name: str, args: list, where: str) -> dict:
    relative = bool(args) and args[-1] == "relative"
    if relative:
        args = args[:-1]
    if name == "choice":
        if not args:
            raise ConfigError(where, "choice() needs at least one value")
        return {"dist": "choice", "values": args}
    if len(args) != 2:
        raise ConfigError(where, f"{name}() takes two arguments, got {len(args)}")
    a, b = ("low", "high") if name == "uniform" else ("mean", "std")
    return {"dist": name, a: args[0], b: args[1], "relative": relative}


def _check_dist(dist: DistributionSpec, where: str) -> None:
    if dist.dist == "uniform" and np.any(np.asarray(dist.low) > np.asarray(dist.high)):
        raise ConfigError(where, "uniform needs low <= high", value=[dist.low, dist.high])
    if dist.dist == "choice" and dist.relative:
        raise ConfigError(where, "relative applies to uniform and normal, not choice")


def draw(rk: RandomKey, base: Any, rng: np.random.Generator) -> Any:
    """One value for ``rk.key``: bounds broadcast over a list-valued key's elements,
    each element drawn independently; ``relative`` adds the draw to ``base``."""
    d = rk.dist
    where = f"--random {rk.spec}"
    if d.dist == "choice":
        return d.values[int(rng.integers(len(d.values)))]
    a, b = (d.low, d.high) if d.dist == "uniform" else (d.mean, d.std)
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if base is None:
        if d.relative:
            raise ConfigError(where, f"relative draw but the scenario has no {rk.key}")
        shape = np.broadcast_shapes(a.shape, b.shape)
    else:
        try:
            shape = np.asarray(base, dtype=float).shape
            np.broadcast_shapes(a.shape, b.shape, shape)
        except ValueError:
            raise ConfigError(
                where,
                f"bounds of shape {a.shape} / {b.shape} do not fit {rk.key} of shape "
                f"{np.shape(base)}",
                hint="give one bound per element, or one per row ([x, y, theta] for poses)",
            ) from None
    x = rng.uniform(a, b, size=shape) if d.dist == "uniform" else rng.normal(a, b, size=shape)
    if d.relative:
        x = np.asarray(base, dtype=float) + x
    return x.tolist() if shape else float(x)


def dotted_get(data: dict, key: str) -> Any:
    node: Any = data
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


# --- the plan ---------------------------------------------------------------------------


def make_plan(
    params: list[str],
    randoms: list[str],
    samples: int | None,
    seed: int,
    declared: dict[str, DistributionSpec],
) -> Plan:
    """Parse the --param / --random texts; ``samples`` without --random draws every key
    the scenario declares."""
    declared = {resolve_key(k, f"sweep.random.{k}"): d for k, d in declared.items()}
    axes = tuple(parse_param(p) for p in params)
    rks = tuple(parse_random(r, declared) for r in randoms)
    if samples is not None and samples < 1:
        raise ConfigError("--samples", "must be at least 1", value=samples)
    if samples is not None and not rks:
        if not declared:
            raise ConfigError(
                "--samples",
                "no --random keys given and the scenario declares none under sweep.random",
                hint="add --random KEY=uniform(lo,hi)",
            )
        rks = tuple(RandomKey(k, d, k) for k, d in declared.items())
    if rks and samples is None:
        raise ConfigError("--random", "random draws need --samples N")
    if not axes and not rks:
        raise ConfigError(
            "--param", "nothing to sweep", hint="give --param KEY=SPEC or --random KEY"
        )
    seen: dict[str, str] = {}
    for key, text in [(a.key, f"--param {a.spec}") for a in axes] + [
        (r.key, f"--random {r.spec}") for r in rks
    ]:
        if key in seen:
            raise ConfigError(text, f"{key} is already swept by {seen[key]}")
        seen[key] = text
    if seed < 0:
        raise ConfigError("--seed", "must be >= 0", value=seed)
    return Plan(axes, rks, samples if rks else 1, seed)


def sample_rng(seed: int, sample: int) -> np.random.Generator:
    """The generator of sample ``sample``: ``SeedSequence(seed).spawn(n)[sample]``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(sample,)))


def plan_runs(plan: Plan, base: dict) -> list[Run]:
    """Every run of the plan, in index order; ``base`` is the scenario data that random
    draws take their shape (and, if relative, their centre) from."""
    draws = []
    for s in range(plan.samples):
        rng = sample_rng(plan.seed, s)
        draws.append({r.key: draw(r, dotted_get(base, r.key), rng) for r in plan.randoms})
    runs = []
    grid = itertools.product(*(a.values for a in plan.axes))
    for g, point in enumerate(grid):
        for s in range(plan.samples):
            values = dict(zip((a.key for a in plan.axes), point, strict=True)) | draws[s]
            sets = tuple(set_string(k, v) for k, v in values.items())
            runs.append(Run(g * plan.samples + s, values, sets))
    return runs
