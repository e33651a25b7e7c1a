"""Print a profile YAML as `-S key=value` overrides for `dvc exp run`, one per line.

Usage: python scripts/profile_args.py profiles/paper.yaml | xargs -d '\\n' dvc exp run
"""

from __future__ import annotations

import json
import sys

import yaml


def flatten(d: dict, prefix: str = "") -> list[tuple[str, object]]:
    out = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out += flatten(v, key + ".")
        else:
            out.append((key, v))
    return out


def main(path: str) -> None:
    with open(path) as f:
        profile = yaml.safe_load(f) or {}
    for key, value in flatten(profile):
        text = json.dumps(value) if isinstance(value, (list, bool)) or value is None else value
        print("-S")
        print(f"{key}={text}")


if __name__ == "__main__":
    main(sys.argv[1])
