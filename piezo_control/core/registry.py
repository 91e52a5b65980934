"""Registries of named classes: the plant blocks, the feed-forward's laws (inverses, prefilters) and the
feedback's laws (controllers) are each looked up by the name a model file or a parameter gives.

A registry entry is a class; ``@REGISTRY.register("name")`` adds it and sets ``cls.type_name``.  Code
outside the package (a lab's own law, a test's toy) registers the same way; to have the ROS nodes and the
launcher's child processes see it too, name its module or file in ``PIEZO_PLUGINS`` (``os.pathsep``- or
comma-separated module names or ``.py`` paths), imported once by the first lookup in every process.
"""
from __future__ import annotations

import importlib
import importlib.util
import os
import re
import sys
from pathlib import Path

PLUGINS_ENV = "PIEZO_PLUGINS"
_loaded: set = set()


class PluginError(ValueError):
    """A module named in PIEZO_PLUGINS that cannot be imported; the message is one line."""


def load_plugins() -> list[str]:
    """Import every module named in ``PIEZO_PLUGINS`` (once per process); returns the names loaded now."""
    done = []
    for item in (s.strip() for s in re.split(rf"[,{re.escape(os.pathsep)}]", os.environ.get(PLUGINS_ENV, ""))):
        if not item or item in _loaded:
            continue
        _loaded.add(item)
        try:
            if item.endswith(".py"):
                path = Path(item)
                name = "piezo_plugin_" + re.sub(r"\W", "_", str(path.resolve()))
                if name in sys.modules:
                    continue
                spec = importlib.util.spec_from_file_location(name, path)
                if spec is None or not path.is_file():
                    raise FileNotFoundError(f"no such file {path}")
                mod = importlib.util.module_from_spec(spec)
                sys.modules[name] = mod
                spec.loader.exec_module(mod)
            else:
                importlib.import_module(item)
        except Exception as exc:   # noqa: BLE001 - any failure of a user's module is reported in one line
            raise PluginError(f"{PLUGINS_ENV}: cannot import '{item}' ({type(exc).__name__}: {exc})") from None
        done.append(item)
    return done


def _origin(cls) -> tuple:
    """(file, qualname): the same class imported twice (a test module loaded again as a plugin) is one."""
    mod = sys.modules.get(cls.__module__)
    return (str(Path(getattr(mod, "__file__", "") or "").resolve()), cls.__qualname__)


class Registry:
    """Named classes of one kind (``kind`` names it in error messages)."""

    def __init__(self, kind: str):
        self.kind = kind
        self._classes: dict[str, type] = {}

    def register(self, name: str):
        def deco(cls):
            old = self._classes.get(name)
            if old is not None and old is not cls and _origin(old) != _origin(cls):
                raise ValueError(f"{self.kind} '{name}' is already registered by {old.__module__}.{old.__qualname__}")
            self._classes[name] = cls
            cls.type_name = name
            return cls
        return deco

    def unregister(self, name: str) -> None:
        self._classes.pop(name, None)

    def get(self, name: str) -> type:
        if name not in self._classes:
            load_plugins()
        try:
            return self._classes[name]
        except KeyError:
            raise ValueError(f"unknown {self.kind} '{name}' (known: {', '.join(self.names())})") from None

    def names(self) -> list[str]:
        return sorted(self._classes)

    def __contains__(self, name) -> bool:
        if name not in self._classes:
            load_plugins()
        return name in self._classes

    def __iter__(self):
        return iter(self.names())

    def __getitem__(self, name: str) -> type:
        return self.get(name)

    def __len__(self) -> int:
        return len(self._classes)
