"""``make upgrade-check``: meet the next release of a dependency before users do.

Resolves the newest versions that pyproject.toml's ranges admit (``uv pip compile --upgrade``)
into a scratch folder, prints what would change against ``requirements.lock``, builds a scratch
venv from that resolution and runs ``make test-fast``'s tests in it.  Nothing in the repository
changes: adopting the result is ``make lock UPGRADE=1``, then the usual tests.  Exit code: the
test run's (0 = the newest versions pass).
"""

from __future__ import annotations

import argparse
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from pipeline import lockfile

REPO = Path(__file__).resolve().parents[1]


def run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    print("+", shlex.join(cmd), flush=True)
    return subprocess.run(cmd, check=False, **kw)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--find-links", default="/opt/wheels", help="folder with the torch CPU wheel")
    ap.add_argument(
        "--scratch", type=Path, default=None, help="scratch folder (default: a temp dir)"
    )
    ap.add_argument("--no-tests", action="store_true", help="only print what would change")
    ap.add_argument(
        "--lock", type=Path, default=REPO / "requirements.lock", help="the lock to compare with"
    )
    args = ap.parse_args()
    scratch = args.scratch or Path(tempfile.mkdtemp(prefix="mvp-upgrade-"))
    scratch.mkdir(parents=True, exist_ok=True)
    new_lock = scratch / "requirements.lock"
    uv = shutil.which("uv") or str(Path(sys.executable).with_name("uv"))  # the locked uv
    compile_cmd = [
        uv, "pip", "compile", "pyproject.toml", "scripts/lock-build.in", "--extra", "dev",
        "--generate-hashes", "--upgrade", "--python-version", "3.11",
        "--python-platform", "x86_64-manylinux_2_36", "--find-links", args.find_links,
        "--no-emit-find-links", "-o", str(new_lock), "--quiet",
    ]  # fmt: skip
    if run(compile_cmd, cwd=REPO).returncode != 0:
        print("upgrade-check: the newest resolution failed (see above)")
        return 1
    old = lockfile.read_pins(args.lock.read_text())
    new = lockfile.read_pins(new_lock.read_text())
    changes = [(n, old.get(n, "-"), new.get(n, "-")) for n in sorted(old | new)]
    changes = [c for c in changes if c[1] != c[2]]
    print(f"upgrade-check: {len(changes)} of {len(new)} packages would change against {args.lock}:")
    for name, a, b in changes:
        print(f"  {name}: {a} -> {b}")
    if args.no_tests or not changes:
        return 0
    venv = scratch / "venv"
    py = venv / "bin" / "python"
    pip = [str(py), "-m", "pip", "install", "-q", "--no-deps"]
    steps = [
        [sys.executable, "-m", "venv", str(venv)],
        [*pip, "--require-hashes", "-r", str(new_lock)],
        [*pip, "--no-build-isolation", "-e", str(REPO)],
    ]
    for step in steps:
        if run(step, cwd=REPO).returncode != 0:
            print("upgrade-check: installing the newest versions failed (see above)")
            return 1
    env = {**os.environ, "PATH": f"{venv / 'bin'}:{os.environ['PATH']}", "VIRTUAL_ENV": str(venv)}
    # the drift test would (rightly) fail here: this venv is the new resolution, not the lock
    tests = [str(py), "-m", "pytest", "-q", "-m", "not slow", "--deselect",
             "tests/test_env.py::test_installed_versions_equal_the_lock"]  # fmt: skip
    rc = run(tests, cwd=REPO, env=env).returncode
    print(f"upgrade-check: tests on the newest versions {'passed' if rc == 0 else 'FAILED'}")
    print(f"upgrade-check: scratch lock {new_lock}; adopt it with `make lock UPGRADE=1`")
    return rc


if __name__ == "__main__":
    sys.exit(main())
