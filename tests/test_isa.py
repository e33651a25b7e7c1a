"""pipeline.isa: every numerical library capped at AVX2 + FMA on AVX-512 CPUs, nothing elsewhere.

The caps are what make a render on an AVX-512 machine byte-identical to an AVX2 machine's
(docs/architecture.md, "One instruction set"). Each library reads its variable when it loads,
and silently ignores one it does not know: a renamed numpy feature or a torch that drops
``ATEN_CPU_CAPABILITY`` would leave the hashes different without an error. So the subprocess
test asks each library what it actually uses.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from pipeline.isa import ISA_ENV, cpu_flags, needs_cap, pin_isa
from tests.conftest import REPO

AVX512 = {"sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl"}
AVX2 = {"sse4_2", "avx", "avx2", "fma"}


def test_only_a_cpu_above_avx2_with_fma_is_capped():
    assert needs_cap(AVX512)
    assert not needs_cap(AVX2)  # already at the level: nothing to change
    assert not needs_cap({"avx512f", "avx2"})  # no FMA: OpenBLAS's Haswell kernels need it
    assert not needs_cap({"fp", "asimd", "sve"})  # ARM
    assert not needs_cap(set())  # flags unreadable (not Linux)


def test_pin_sets_each_cap_once_and_keeps_the_users_own():
    env = {"OPENBLAS_CORETYPE": "Zen"}
    set_now = pin_isa(env, flags=AVX512)
    assert env["OPENBLAS_CORETYPE"] == "Zen" and "OPENBLAS_CORETYPE" not in set_now
    assert {k: env[k] for k in set_now} == {k: v for k, v in ISA_ENV.items() if k in set_now}
    assert set(set_now) == set(ISA_ENV) - {"OPENBLAS_CORETYPE"}
    assert pin_isa(env, flags=AVX512) == {}  # idempotent


def test_a_users_numpy_enable_list_keeps_numpy_loadable():
    """numpy refuses to load with NPY_ENABLE_CPU_FEATURES and NPY_DISABLE_CPU_FEATURES both set:
    a user's enable list means no disable list is added (the other caps still are)."""
    env = {"NPY_ENABLE_CPU_FEATURES": "X86_V2"}  # numpy 2.4's baseline: valid on any x86-64
    set_now = pin_isa(env, flags=AVX512)
    assert "NPY_DISABLE_CPU_FEATURES" not in env
    assert set(set_now) == set(ISA_ENV) - {"NPY_DISABLE_CPU_FEATURES"}
    probe = subprocess.run(
        [sys.executable, "-c", "import numpy"],
        env={**{k: v for k, v in os.environ.items() if k != "NPY_DISABLE_CPU_FEATURES"}, **env},
        capture_output=True,
        text=True,
    )
    assert probe.returncode == 0, probe.stderr[-500:]


def test_native_isa_opt_out_and_other_cpus_set_nothing():
    assert pin_isa({"MVP_NATIVE_ISA": "1"}, flags=AVX512) == {}
    env: dict[str, str] = {}
    assert pin_isa(env, flags=AVX2) == {} and env == {}
    assert pin_isa({"MVP_NATIVE_ISA": "0"}, flags=AVX512) != {}  # "0" is not an opt-out


def test_cpu_flags_reads_the_flags_line(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu avx2 fma avx512f\nbugs\t\t: none\n")
    assert cpu_flags(info) == {"fpu", "avx2", "fma", "avx512f"}
    assert cpu_flags(tmp_path / "missing") == set()


PROBE = """
import json, stages  # what every `mvp` command imports first
import numpy as np, torch
from numpy._core._multiarray_umath import __cpu_features__ as f
from threadpoolctl import threadpool_info  # numpy's np.show_runtime reads it the same way
blas = [c.get("architecture") for c in threadpool_info() if c.get("internal_api") == "openblas"]
print(json.dumps({"np_v4": f["X86_V4"], "np_icl": f["AVX512_ICL"], "np_v3": f["X86_V3"],
                  "openblas": blas, "torch": torch.backends.cpu.get_cpu_capability()}))
"""


def test_each_library_runs_at_the_pinned_level_in_an_mvp_process():
    env = {k: v for k, v in os.environ.items() if k not in ISA_ENV and k != "MVP_NATIVE_ISA"}
    out = subprocess.run(
        [sys.executable, "-c", PROBE], cwd=REPO, env=env, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    flags = cpu_flags()
    if not needs_cap(flags):
        if {"avx2", "fma"} <= flags:  # an AVX2 machine: the level the caps pin, natively
            assert got["np_v3"] and not got["np_v4"] and got["torch"] == "AVX2", got
        pytest.skip("this CPU is not above AVX2: the caps change nothing here")
    assert got["np_v3"] and not got["np_v4"] and not got["np_icl"], got
    assert got["openblas"] and all(a == "Haswell" for a in got["openblas"]), got
    assert got["torch"] == "AVX2", got


def test_the_test_process_itself_is_pinned():
    """conftest.py pins before numpy loads; a pytest plugin that imports numpy first breaks it."""
    if not needs_cap(cpu_flags()):
        pytest.skip("this CPU is not above AVX2: the caps change nothing here")
    from numpy._core._multiarray_umath import __cpu_features__ as f

    assert f["X86_V3"] and not f["X86_V4"] and not f["AVX512_ICL"], (
        "numpy loaded with AVX-512 kernels in the test process: a pytest plugin imported it "
        "before tests/conftest.py (disable it with -p no:<name> in pyproject's addopts)"
    )
