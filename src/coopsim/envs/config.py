"""The environments' settings: the scenario's ``env:`` section (coopsim.config.EnvSpec).

    env:
      reward:            # weights of the named reward terms (rewards.py); null: default
        formation: 1.0
        tracking: 1.0
        effort: 0.01
        collision: 10.0
        safety: 1.0
        termination: 100.0

The scenario's ``env:`` key is the default; a separate YAML file holding that one key, or
a dict (``CoopEnv(scenario, reward={...})``), overrides it.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import ValidationError

from coopsim.config import EnvSpec, RewardSpec
from coopsim.errors import ConfigError

__all__ = ["EnvSpec", "RewardSpec", "env_spec"]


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
