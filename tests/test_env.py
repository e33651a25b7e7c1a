"""The environment is the lock: installed versions, pyproject's ranges and the set-up agree."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib

from packaging.requirements import Requirement

from pipeline import lockfile
from tests.conftest import REPO

LOCK = REPO / "requirements.lock"


def pins() -> dict[str, str]:
    return lockfile.read_pins(LOCK.read_text())


def test_installed_versions_equal_the_lock():
    d = lockfile.drift(pins(), lockfile.installed())
    assert not d, (
        f"the installed environment differs from {LOCK.name}:\n{d.describe()}\n"
        "run `make setup` (it installs exactly the lock and removes what it does not name); "
        "if the lock itself is out of date, `make lock` on purpose"
    )


def test_drift_is_detected_when_a_version_differs():
    """The check above must fail when its condition is broken: bump one locked version."""
    have = lockfile.installed()
    locked = pins()
    name = "mujoco"
    bumped = LOCK.read_text().replace(f"{name}=={locked[name]}", f"{name}==0.0.1")
    d = lockfile.drift(lockfile.read_pins(bumped), have)
    assert d.changed == {name: ("0.0.1", have[name])}
    assert not d.missing and bool(d)
    d2 = lockfile.drift({**locked, "not-a-package": "1.0"}, have)
    assert d2.missing == ["not-a-package"]
    d3 = lockfile.drift({k: v for k, v in locked.items() if k != "numpy"}, have)
    assert d3.extra == ["numpy"]


def test_read_pins_parses_hashed_multiline_entries():
    text = (
        "# header\nOpen3D_cpu==0.20.0 \\\n    --hash=sha256:ab \\\n    --hash=sha256:cd\n"
        "    # via mvp\ntorch==2.13.0+cpu \\\n    --hash=sha256:ef\n"
    )
    assert lockfile.read_pins(text) == {"open3d-cpu": "0.20.0", "torch": "2.13.0+cpu"}


def test_every_locked_entry_has_a_hash():
    """pip's --require-hashes refuses a lock with an unhashed entry: catch it before a user."""
    entries = re.split(r"(?m)^(?=[A-Za-z0-9])", LOCK.read_text())
    unhashed = [e.split()[0] for e in entries if "==" in e.split("\n")[0] and "--hash=" not in e]
    assert not unhashed


def test_pyproject_ranges_admit_the_locked_versions():
    meta = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    reqs = list(meta["dependencies"]) + list(meta["optional-dependencies"]["dev"])
    locked = pins()
    for line in reqs:
        r = Requirement(line)
        name = lockfile.normalise(r.name)
        assert name in locked, f"pyproject dependency {r.name} is not in {LOCK.name}: `make lock`"
        assert r.specifier.contains(locked[name], prereleases=True), (
            f"{LOCK.name} pins {name}=={locked[name]} outside pyproject's {r.specifier}: `make lock`"
        )


def test_setup_reruns_when_the_lock_changes():
    """The .venv stamp depends on the lock, so a stale .venv is never kept."""
    out = subprocess.run(
        ["make", "-n", "-W", LOCK.name, "setup"], cwd=REPO, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    assert "scripts/setup.sh" in out.stdout


def test_lockfile_cli_reports_drift(tmp_path):
    bad = tmp_path / "requirements.lock"
    bad.write_text(LOCK.read_text().replace(f"numpy=={pins()['numpy']}", "numpy==0.0.1"))
    out = subprocess.run(
        [sys.executable, "-m", "pipeline.lockfile", "check", str(bad)],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 1
    assert "numpy: lock 0.0.1" in out.stdout
