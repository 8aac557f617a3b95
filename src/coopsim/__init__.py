"""coopsim: cooperative control of nonholonomic mobile robots (Dong & Farrell) on MuJoCo.

    from coopsim import Simulation      # the Python API (coopsim.simulation)

Names resolve when first used (PEP 562), so ``import coopsim`` does no work.
"""

from __future__ import annotations

__version__ = "0.1.0"

_EXPORTS = {
    "Simulation": "coopsim.simulation",
    "Result": "coopsim.simulation",
    "Controller": "coopsim.control.base",
    "load_scenario": "coopsim.config",
}

__all__ = ["__version__", *sorted(_EXPORTS)]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'coopsim' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(module), name)


def __dir__() -> list[str]:
    return __all__
