"""scripts/compile_probe.py: the network compiles as one graph and agrees with its trace."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "compile_probe.py"
SPEC = importlib.util.spec_from_file_location("compile_probe", SCRIPT)
compile_probe = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(compile_probe)


@pytest.mark.slow  # an inductor compile of the default network: 10-20 s on 2 cores
def test_the_compiled_network_gives_the_traced_outputs():
    """In its own process: a compile leaves dynamo's caches, inductor's worker pool and
    setuptools' vendored packages on sys.path behind, none of which the other tests expect."""
    run = subprocess.run(
        [sys.executable, str(SCRIPT), "--variants", "default", "--rounds", "2"],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=SCRIPT.parents[1],
    )
    assert run.returncode == 0, run.stderr[-2000:]
    res = json.loads(run.stdout.strip().splitlines()[-1])["default"]
    assert res["max_abs_diff"] < 1e-5
    assert res["traced_ms"] > 0 and res["compiled_ms"] > 0 and res["traced_over_compiled"] > 0


def test_an_unknown_variant_is_refused():
    with pytest.raises(SystemExit, match="unknown"):
        compile_probe.main(["--variants", "fast"])
