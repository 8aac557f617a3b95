"""A controller of the user's own, named in a scenario (``controller.custom``) or on the
command line (``--controller package.module:Class``).

The class is imported by its path and instantiated once per run: with the run's built
scenario (coopsim.build.Built: m, n, dt, graphs, formation, reference, ...) when its
constructor takes an argument, else with none. It implements coopsim.control.base's
Controller (``n_message``, ``message``, ``virtual_message``, ``control``) for one run's
(m, n) states; the loop checks its outputs before the run. The module must be importable
where the run happens: installed, or on PYTHONPATH (sweep workers import it too).
"""

from __future__ import annotations

import importlib
import inspect
import re

from coopsim.errors import ConfigError

PATTERN = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")


def load_controller(path: str, built=None, *, field: str = "controller.custom"):
    """An instance of the class at ``package.module:Class`` (module docstring)."""
    if not isinstance(path, str) or not PATTERN.match(path):
        raise ConfigError(
            field,
            "expected package.module:Class, the import path of a controller class",
            value=path,
            hint="e.g. --controller mypkg.laws:Consensus (the module must be importable)",
        )
    module_name, class_name = path.split(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ConfigError(
            field,
            f"cannot import module {module_name!r}: {exc}",
            value=path,
            hint="install it, or put its folder on PYTHONPATH",
        ) from None
    cls = getattr(module, class_name, None)
    if cls is None or not callable(cls):
        raise ConfigError(field, f"module {module_name!r} has no class {class_name!r}", value=path)
    try:
        params = [
            p
            for p in inspect.signature(cls).parameters.values()
            if p.default is p.empty and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
        ]
    except (TypeError, ValueError):
        params = []
    try:
        return cls(built) if params else cls()
    except Exception as exc:  # the user's constructor: its failure is bad input
        raise ConfigError(
            field, f"{path}() raised {type(exc).__name__}: {exc}", value=path
        ) from None
