"""Engines by name: each stage with more than one method keeps a :class:`Registry` of them.

An entry is ``"module:Class"``, imported only when that engine is chosen, so an engine's heavy
dependencies (torch for the learned one) cost nothing to the others. A name that is not
registered, or an engine whose module or dependency is missing, is a :class:`Fire3DError` that
says which engines exist or which module is missing. Adding an engine is a new module and one
line in its stage's registry; no pipeline code changes.
"""

import importlib

from backend.errors import Fire3DError


class Registry:
    def __init__(self, stage: str, entries: dict[str, str]):
        self.stage = stage
        self.entries = dict(entries)

    def names(self) -> list[str]:
        return list(self.entries)

    def load(self, name: str) -> type:
        """The engine class registered as ``name``."""
        if name not in self.entries:
            raise Fire3DError(f"there is no {self.stage} engine called {name!r}; the registered ones are "
                              f"{', '.join(self.entries)}.", code="bad_option")
        module_name, _, attr = self.entries[name].partition(":")
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            raise Fire3DError(f"the {name} {self.stage} engine cannot load: the module {exc.name} is missing from "
                              "the backend environment. Run scripts/setup.sh (or Set up backend in Blender) "
                              "again.", code="setup") from None
        return getattr(module, attr)

    def create(self, name: str, config):
        """An instance of engine ``name`` built from the job's configuration."""
        return self.load(name)(config)
