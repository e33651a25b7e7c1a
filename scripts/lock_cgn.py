"""``make lock`` (second half): requirements-cgn.lock, the optional Contact-GraspNet stack.

The lock holds only what the ``cgn`` extra adds to requirements.lock, with hashes:

1. pyproject's ``cgn`` extra, resolved together with the project and constrained to
   requirements.lock (``-c``), so every package the two share keeps the main lock's version;
   the entries already in requirements.lock are dropped;
2. ``cgn-pytorch`` itself, resolved with ``--no-deps``: its metadata pins ~50 packages exactly
   (torch==2.1.1, numpy==1.26.2, ...), which no modern environment can meet; the modules it imports
   are what (1) provides (docs/contact_graspnet.md).

Usage: ``python scripts/lock_cgn.py UV_COMPILE_ARGS...`` (the Makefile passes the main lock's
platform arguments).  Writes requirements-cgn.lock atomically.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pipeline import lockfile  # noqa: E402

MAIN = REPO / "requirements.lock"
OUT = REPO / "requirements-cgn.lock"
NODEPS = REPO / "scripts" / "lock-cgn-nodeps.in"
HEADER = """\
# The optional Contact-GraspNet stack (`make setup-cgn`; `make test` installs it), on top of
# requirements.lock: written by `make lock` (scripts/lock_cgn.py), do not edit.
"""


def compile_(args: list[str], out: Path) -> str:
    cmd = ["uv", "pip", "compile", "--quiet", *args, "-o", str(out)]
    subprocess.run(cmd, check=True, cwd=REPO)
    return out.read_text()


def main(argv: list[str]) -> int:
    platform = argv  # --python-version ... --find-links ... (as for the main lock)
    main_blocks = lockfile.blocks(MAIN.read_text())
    with tempfile.TemporaryDirectory() as tmp:
        full = compile_(
            [
                "pyproject.toml",
                "scripts/lock-build.in",
                "--extra",
                "dev",
                "--extra",
                "cgn",
                "--generate-hashes",
                "-c",
                str(MAIN),
                *platform,
            ],
            Path(tmp) / "full.lock",
        )
        nodeps = compile_(
            [str(NODEPS), "--no-deps", "--generate-hashes", *platform], Path(tmp) / "nodeps.lock"
        )
    added = {n: b for n, b in lockfile.blocks(full).items() if n not in main_blocks}
    changed = [
        n
        for n, b in lockfile.blocks(full).items()
        if n in main_blocks and lockfile.read_pins(b) != lockfile.read_pins(main_blocks[n])
    ]
    if changed:
        raise SystemExit(f"lock_cgn: the cgn extra moved pins of requirements.lock: {changed}")
    added.update(lockfile.blocks(nodeps))
    text = HEADER + "".join(added[n] for n in sorted(added))
    fd, tmp_path = tempfile.mkstemp(dir=REPO, prefix=".requirements-cgn.")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp_path, OUT)
    print(f"lock_cgn: {OUT.name}: {len(added)} packages on top of {MAIN.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
