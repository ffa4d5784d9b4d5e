"""Plugins: the user's own modules that register algorithms or tasks, imported by name before a config is built.

An algorithm (``apaa_jax.agents.register``) or a task (``apaa_jax.envs.register_env``) defined outside
the package is one module with one register call; ``plugins=my_lab.algos,my_lab.tasks`` on a command line
(``python -m apaa_jax.train``, ``--help`` too) imports those modules first, so their names are known to
``algo=`` and ``env=``. The key is saved in the run's config.yaml like any other, so ``resume=``,
``apaa_jax.evaluate`` and ``apaa_jax.render`` import the same modules before they rebuild the config.
A module is imported once per process (Python's own rule); importing it again registers nothing twice.
"""

from __future__ import annotations

import importlib
from typing import Any

from apaa_jax.core.errors import ConfigError

__all__ = ["plugin_names", "import_plugins"]


def plugin_names(value: Any) -> tuple[str, ...]:
    """The module names of a ``plugins`` value (a comma-separated string or a list), checked to be dotted
    Python names; ConfigError naming the key otherwise."""
    if value is None or value == "":
        return ()
    items = value.split(",") if isinstance(value, str) else value
    if not isinstance(items, (list, tuple)) or not all(isinstance(item, str) for item in items):
        raise ConfigError(f"plugins: expected a comma-separated list of module names, got {value!r}")
    names = tuple(item.strip() for item in items if item.strip())
    for name in names:
        if not all(part.isidentifier() for part in name.split(".")):
            raise ConfigError(f"plugins: {name!r} is not a module name (dotted Python identifiers, as in "
                              f"my_lab.algos)")
    return names


def import_plugins(value: Any) -> tuple[str, ...]:
    """Import every module of a ``plugins`` value (``plugin_names``), in order; return their names.
    A module that cannot be found, or whose import fails, is one ConfigError naming it and why."""
    names = plugin_names(value)
    for name in names:
        try:
            importlib.import_module(name)
        except ModuleNotFoundError as err:
            if err.name and (name == err.name or name.startswith(err.name + ".")):
                raise ConfigError(f"plugins: no module named {name!r} on the Python path (PYTHONPATH, or an "
                                  f"installed package)") from None
            raise ConfigError(f"plugins: importing {name!r} failed: {type(err).__name__}: {err}") from err
        except Exception as err:  # the plugin's own error (a bad registration, say), told in one line
            raise ConfigError(f"plugins: importing {name!r} failed: {type(err).__name__}: {err}") from err
    return names
