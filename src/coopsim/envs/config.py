"""The environments' settings: the ``env:`` section (for now in a file of its own).

    env:
      reward:            # weights of the named reward terms (rewards.py); null: default
        formation: 1.0
        tracking: 1.0
        effort: 0.01
        collision: 10.0
        safety: 1.0
        termination: 100.0

:class:`EnvSpec` is written to become the scenario's top-level ``env:`` key
(coopsim.config.Scenario) as it stands: same strictness (unknown keys are errors, frozen,
strict types, finite numbers). Until then it is read from a separate YAML file holding
that one key, or given as a dict (``CoopEnv(scenario, reward={...})``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from coopsim.errors import ConfigError

NonNegFloat = Annotated[float, Field(ge=0)]


class _Model(BaseModel):  # the same base as coopsim.config's
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class RewardSpec(_Model):
    """Weights of the reward terms (docs/ENVS.md; each >= 0). null: the term's default
    where it applies to the scenario and mode, 0 where it does not; a nonzero weight on a
    term that does not apply (tracking without a reference, collision or safety without
    robots or without the safety filter) is an error."""

    formation: NonNegFloat | None = None
    tracking: NonNegFloat | None = None
    effort: NonNegFloat | None = None
    collision: NonNegFloat | None = None
    safety: NonNegFloat | None = None
    termination: NonNegFloat | None = None


class EnvSpec(_Model):
    """The RL environments' settings (coopsim.envs): the reward's weights."""

    reward: RewardSpec = RewardSpec()


def env_spec(source=None, *, reward: dict | None = None, default: EnvSpec | None = None) -> EnvSpec:
    """The env settings from ``source`` (an EnvSpec; a dict of the ``env:`` section; or a
    YAML file whose one top-level key is ``env:``) or from ``reward`` (a dict of weights):
    one or the other, not both; with neither, ``default`` (the scenario's ``env:`` once
    coopsim.config has it) or the defaults. ConfigError naming the field on a bad key or
    value."""
    if reward is not None:
        if source is not None:
            raise ConfigError(
                "reward",
                "give the reward weights either as reward= or in env_config, not both",
            )
        source = {"reward": reward}
    if source is None:
        return EnvSpec() if default is None else default
    if isinstance(source, EnvSpec):
        return source
    where = "env"
    if isinstance(source, str | Path):
        from coopsim.config import read_yaml

        data = read_yaml(source)
        if set(data) != {"env"}:
            raise ConfigError(
                str(source),
                f"an env settings file holds one top-level key, env:, found {sorted(data)}",
                hint="write env: {reward: {formation: 1.0, ...}}",
            )
        source, where = data["env"], f"{source}: env"
    if not isinstance(source, dict):
        raise ConfigError(
            "env", f"expected a mapping {{reward: {{...}}}}, got {type(source).__name__}"
        )
    try:
        return EnvSpec.model_validate(source)
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        path = ".".join(str(p) for p in err["loc"])
        got = err.get("input")
        shown = "" if isinstance(got, dict) or err["type"] == "missing" else f" (got {got!r})"
        names = ", ".join(RewardSpec.model_fields)
        hint = f"; env.reward takes {names}" if err["type"] == "extra_forbidden" else ""
        raise ConfigError(f"{where}.{path}", f"{err['msg']}{shown}{hint}") from None
