"""The backend's settings as the Blender side sees them (bpy-free).

``config_schema.json`` beside this file is the output of ``python -m backend config --schema``:
every setting by dotted path with its default, choices, range and help. Blender never imports
the backend, so the preferences read their defaults and choice lists from this copy, and a
test keeps it identical to the backend's configuration.
"""

import functools
import json
from pathlib import Path

SCHEMA_FILE = Path(__file__).with_name("config_schema.json")


@functools.cache
def schema() -> dict[str, dict]:
    return json.loads(SCHEMA_FILE.read_text(encoding="utf-8"))


def default(path: str):
    return schema()[path]["default"]


def choices(path: str) -> list:
    return list(schema()[path]["choices"])


def describe(path: str) -> str:
    return schema()[path]["help"]


def minimum(path: str):
    return schema()[path].get("min")


def enum_items(path: str, labels: dict | None = None) -> list[tuple[str, str, str]]:
    """Blender EnumProperty items for a choice setting: (value as text, label, description)."""
    labels = labels or {}
    return [(str(c), labels.get(c, str(c).replace("_", " ").title()), "") for c in choices(path) if c is not None]


def changed_options(values: dict[str, object]) -> dict:
    """The nested ``options`` of a reconstruct request: only the settings that differ from their default."""
    options: dict = {}
    for path, value in values.items():
        if value == default(path):
            continue
        node = options
        *sections, name = path.split(".")
        for section in sections:
            node = node.setdefault(section, {})
        node[name] = value
    return options
