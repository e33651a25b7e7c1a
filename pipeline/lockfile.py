"""The environment lock (``requirements.lock``) against what is installed.

``requirements.lock`` pins every transitive dependency with its hashes (``make lock`` writes it,
``scripts/setup.sh`` installs exactly it).  This module reads the pins and compares them with the
installed distributions (``importlib.metadata``), so a version that drifted from the lock fails
a fast test instead of surprising a user, and ``make upgrade-check`` can say what a newer
resolution would change.  Standard library only: set-up runs it before anything else is
installed.  Usage: ``python -m pipeline.lockfile check|extras [LOCK ...]`` (several locks are
read as their union: ``requirements.lock`` plus the optional ``requirements-cgn.lock``).
"""

from __future__ import annotations

import re
import sys
import sysconfig
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

PIN = re.compile(r"(?m)^([A-Za-z0-9][A-Za-z0-9_.\-]*)==([^\s\\;]+)")
PROJECT = "mvp"  # the project itself is installed editable, not from the lock


def normalise(name: str) -> str:
    """PEP 503 name: ``Open3D_cpu`` -> ``open3d-cpu``."""
    return re.sub(r"[-_.]+", "-", name).lower()


def read_pins(text: str) -> dict[str, str]:
    """``name==version`` lines of a pip requirements lock -> {normalised name: version}."""
    pins = {normalise(n): v for n, v in PIN.findall(text)}
    if not pins:
        raise ValueError("no `name==version` pins found: is this a requirements lock?")
    return pins


def blocks(text: str) -> dict[str, str]:
    """A uv/pip-compile lock -> {normalised name: its entry} (the pin line, hashes and comments)."""
    out: dict[str, str] = {}
    for entry in re.split(r"(?m)^(?=[A-Za-z0-9])", text):
        m = PIN.match(entry)
        if m:
            out[normalise(m.group(1))] = entry if entry.endswith("\n") else entry + "\n"
    return out


def read_locks(paths: list[Path]) -> dict[str, str]:
    """The union of several locks' pins; a package pinned to two versions is an error."""
    pins: dict[str, str] = {}
    for path in paths:
        for name, version in read_pins(path.read_text()).items():
            if pins.get(name, version) != version:
                raise ValueError(f"{path}: {name}=={version}, another lock pins {pins[name]}")
            pins[name] = version
    return pins


def site_dirs() -> list[str]:
    """The interpreter's install directories (its environment's site-packages), where pip puts
    what it installs from the lock."""
    paths = sysconfig.get_paths()
    return sorted({paths["purelib"], paths["platlib"]})


def installed() -> dict[str, str]:
    """{normalised name: version} of every distribution installed in the interpreter's
    environment (:func:`site_dirs`).  Not every one on ``sys.path``: importing setuptools puts
    its ``setuptools/_vendor`` there, whose private copies of importlib-metadata, packaging,
    zipp and others would read as drifted or extra packages (an inductor compile imports
    setuptools, so a test run that compiled once reported a drift that was not there)."""
    found: dict[str, str] = {}
    for d in metadata.distributions(path=site_dirs()):
        found.setdefault(normalise(d.metadata["Name"]), d.version)  # the first on the path wins
    return found


@dataclass(frozen=True)
class Drift:
    """How an environment differs from a lock."""

    changed: dict[str, tuple[str, str]]  # name -> (locked, installed)
    missing: list[str]  # locked, not installed
    extra: list[str]  # installed, not locked (the project itself excepted)

    def __bool__(self) -> bool:
        return bool(self.changed or self.missing or self.extra)

    def describe(self) -> str:
        lines = [f"  {n}: lock {a}, installed {b}" for n, (a, b) in sorted(self.changed.items())]
        lines += [f"  {n}: in the lock, not installed" for n in self.missing]
        lines += [f"  {n}: installed, not in the lock" for n in self.extra]
        return "\n".join(lines)


def drift(pins: dict[str, str], have: dict[str, str]) -> Drift:
    """Compare locked pins with installed versions (both keyed by normalised name)."""
    changed = {n: (v, have[n]) for n, v in pins.items() if n in have and have[n] != v}
    missing = sorted(n for n in pins if n not in have)
    extra = sorted(n for n in have if n not in pins and n != PROJECT)
    return Drift(changed, missing, extra)


def select(argv: list[str]) -> int:
    """``select LOCK NAME...``: those entries of LOCK, as a requirements file on stdout."""
    got = blocks(Path(argv[1]).read_text())
    names = [normalise(n) for n in argv[2:]]
    absent = [n for n in names if n not in got]
    if absent:
        print(f"{argv[1]} does not pin {absent}", file=sys.stderr)
        return 1
    print("".join(got[n] for n in names), end="")
    return 0


def main(argv: list[str]) -> int:
    cmd = argv[0] if argv else "check"
    if cmd == "select":
        return select(argv)
    locks = [Path(a) for a in argv[1:]] or [Path("requirements.lock")]
    lock = " + ".join(str(p) for p in locks)
    pins = read_locks(locks)
    d = drift(pins, installed())
    if cmd == "extras":  # names to uninstall so the venv is exactly the lock
        print(" ".join(d.extra))
        return 0
    if cmd != "check":
        print(f"usage: python -m pipeline.lockfile check|extras [LOCK ...] (got {cmd!r})")
        return 2
    if d:
        print(f"this environment differs from {lock}:\n{d.describe()}\nrun `make setup`")
        return 1
    print(f"environment matches {lock} ({len(pins)} pins)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
