"""One instruction-set level for every numerical library, so artifacts match across x86 CPUs.

numpy, OpenBLAS, Mesa's llvmpipe, torch (ATen), oneDNN and MKL each pick kernels for the CPU
they run on. On a CPU with AVX-512 some of those paths give other float bits than the AVX2
ones: numpy's AVX-512 exp, log1p, arccos and power do, and the render stage's views match an
AVX2 machine's only with OpenBLAS held to its Haswell kernels. Without the caps the views differ
by 4 bytes of compressed chunks, and every later artifact follows (docs/results.md, "End to
end: the record", sessions 11 and 26). A DVC remote filled on one machine was then not
reproduced hash for hash on another.

:func:`pin_isa` caps each library at AVX2 + FMA (x86-64-v3), the level of the machines this
project's committed artifacts come from. It only does so on a CPU that has AVX2 and FMA and
more (AVX-512): there the caps change which kernels run, never whether they can. On an AVX2
CPU it changes nothing; on other CPUs (older x86, ARM) it sets nothing, since their artifacts
cannot match anyway. Each variable is set only where the user has not set it (numpy's cap
also not where the user has set ``NPY_ENABLE_CPU_FEATURES``: numpy refuses both), and
``MVP_NATIVE_ISA=1`` turns the whole cap off (the native kernels, other hashes). The variables
are read when each library loads, so this runs before anything imports numpy: first thing in
``stages/__init__.py`` (every ``mvp`` command) and in ``tests/conftest.py``. Worker processes
inherit it. docs/architecture.md, "One instruction set", has the measurements.
"""

from __future__ import annotations

import os
from pathlib import Path

#: Caps at AVX2 + FMA, each read by one library when it loads.
ISA_ENV = {
    # numpy's dispatched kernels above X86_V3 (AVX2 + FMA): names from numpy 2.4's
    # np.show_runtime(); one that this machine lacks is ignored
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
    "OPENBLAS_CORETYPE": "Haswell",  # numpy's and scipy's BLAS: the AVX2 + FMA kernels
    "GALLIUM_OVERRIDE_CPU_CAPS": "avx",  # Mesa (llvmpipe): clears AVX-512 from its CPU caps
    "ATEN_CPU_CAPABILITY": "avx2",  # torch's vectorised CPU kernels
    "ONEDNN_MAX_CPU_ISA": "AVX2",  # torch's convolutions (oneDNN)
    "MKL_ENABLE_INSTRUCTIONS": "AVX2",  # torch's BLAS (MKL)
}


def cpu_flags(cpuinfo: Path = Path("/proc/cpuinfo")) -> set[str]:
    """The host CPU's feature flags (Linux), or an empty set where they cannot be read."""
    try:
        text = cpuinfo.read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def needs_cap(flags: set[str]) -> bool:
    """True on a CPU above the pinned level: AVX2 and FMA, and AVX-512 as well."""
    return {"avx2", "fma"} <= flags and "avx512f" in flags


def pin_isa(env: dict[str, str] | None = None, flags: set[str] | None = None) -> dict[str, str]:
    """Set :data:`ISA_ENV`'s defaults in ``env`` (``os.environ``); returns what was set."""
    env = os.environ if env is None else env
    if env.get("MVP_NATIVE_ISA", "") not in ("", "0"):
        return {}
    if not needs_cap(cpu_flags() if flags is None else flags):
        return {}
    # numpy refuses to load with both of its variables set: a user's own enable list wins
    mine = set(env) | ({"NPY_DISABLE_CPU_FEATURES"} if "NPY_ENABLE_CPU_FEATURES" in env else set())
    set_now = {k: v for k, v in ISA_ENV.items() if k not in mine}
    env.update(set_now)
    return set_now
