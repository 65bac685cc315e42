"""``python -m backend config [--schema] [settings...]``: the configuration, resolved or described.

Without ``--schema`` it prints the full configuration as JSON (the defaults, with any settings
given applied): a starting point for ``--config FILE.json``. ``--schema`` prints every setting by
dotted path with its default, choices, range and help; ``fire3d_blender/config_schema.json`` (the
Blender preferences' copy) is exactly this output.
"""

import argparse
import json


def add_arguments(p: argparse.ArgumentParser) -> None:
    from backend import config

    p.add_argument("--schema", action="store_true", help="print every setting's default, choices and help instead")
    config.add_arguments(p)


def schema_json() -> str:
    from backend import config

    return json.dumps(config.schema(), indent=1) + "\n"


def run(args: argparse.Namespace) -> int:
    from backend import config
    from backend.settings import to_dict

    if args.schema:
        print(schema_json(), end="")
    else:
        print(json.dumps(to_dict(config.from_arguments(args)), indent=1))
    return 0
