"""The environment is the lock: installed versions, pyproject's ranges and the set-up agree."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement

from pipeline import lockfile
from tests.conftest import REPO

LOCK = REPO / "requirements.lock"
CGN_LOCK = REPO / "requirements-cgn.lock"
# scripts/setup_cgn.sh leaves this stamp in the venv it installed the optional extra into
CGN_INSTALLED = (Path(sys.prefix) / ".installed-cgn").exists()


def pins() -> dict[str, str]:
    """The pins this venv must match: the main lock, plus the cgn lock once it is installed."""
    return lockfile.read_locks([LOCK, CGN_LOCK] if CGN_INSTALLED else [LOCK])


def test_installed_versions_equal_the_lock():
    locks = [LOCK, CGN_LOCK] if CGN_INSTALLED else [LOCK]
    d = lockfile.drift(pins(), lockfile.installed())
    assert not d, (
        f"the installed environment differs from {' + '.join(p.name for p in locks)}:\n"
        f"{d.describe()}\n"
        "run `make setup` (it installs exactly the lock and removes what it does not name); "
        "if the lock itself is out of date, `make lock` on purpose"
    )


def test_copies_vendored_onto_sys_path_are_not_installed(tmp_path, monkeypatch):
    """Importing setuptools puts ``setuptools/_vendor`` on sys.path, with its own older copies
    of packaging, zipp and others: the installed environment is the site-packages' only."""
    vendor = tmp_path / "_vendor"
    for name, version in (("packaging", "0.0.1"), ("zz-vendored-only", "1.0")):
        info = vendor / f"{name.replace('-', '_')}-{version}.dist-info"
        info.mkdir(parents=True)
        (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    before = lockfile.installed()
    monkeypatch.syspath_prepend(str(vendor))
    after = lockfile.installed()
    assert after == before
    assert "zz-vendored-only" not in after and after["packaging"] != "0.0.1"


def test_the_cgn_lock_adds_to_the_main_lock_and_pins_the_extra():
    main, cgn = lockfile.blocks(LOCK.read_text()), lockfile.blocks(CGN_LOCK.read_text())
    assert cgn and not set(cgn) & set(main), "requirements-cgn.lock repeats main-lock packages"
    assert all("--hash=sha256:" in b for b in cgn.values()), "unhashed entry: `make lock`"
    extra = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    everything = {
        **lockfile.read_pins(LOCK.read_text()),
        **lockfile.read_pins(CGN_LOCK.read_text()),
    }
    for line in extra["optional-dependencies"]["cgn"]:
        r = Requirement(line)
        name = lockfile.normalise(r.name)
        assert name in everything, f"cgn extra {r.name} is in neither lock: `make lock`"
        assert r.specifier.contains(everything[name], prereleases=True), name
    nodeps = (REPO / "scripts" / "lock-cgn-nodeps.in").read_text()
    for name, version in lockfile.read_pins(nodeps).items():
        assert lockfile.read_pins(cgn[name]) == {name: version}


def test_lock_union_refuses_two_versions_of_one_package(tmp_path):
    a, b = tmp_path / "a.lock", tmp_path / "b.lock"
    a.write_text("numpy==2.0.0 \\\n    --hash=sha256:00\n")
    b.write_text("numpy==2.1.0 \\\n    --hash=sha256:11\nscipy==1.0 \\\n    --hash=sha256:22\n")
    with pytest.raises(ValueError, match="numpy"):
        lockfile.read_locks([a, b])
    assert lockfile.read_locks([a]) == {"numpy": "2.0.0"}
    sel = subprocess.run(
        [sys.executable, "-m", "pipeline.lockfile", "select", str(b), "scipy"],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert sel.returncode == 0 and sel.stdout == "scipy==1.0 \\\n    --hash=sha256:22\n"


def test_drift_is_detected_when_a_version_differs():
    """The check above must fail when its condition is broken: bump one locked version."""
    have = lockfile.installed()
    locked = pins()
    name = "mujoco"
    bumped = LOCK.read_text().replace(f"{name}=={locked[name]}", f"{name}==0.0.1")
    d = lockfile.drift({**locked, **lockfile.read_pins(bumped)}, have)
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
