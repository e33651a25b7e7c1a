"""scripts/compile_probe.py: the network compiles as one graph and agrees with its trace."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

SPEC = importlib.util.spec_from_file_location(
    "compile_probe", Path(__file__).resolve().parents[1] / "scripts" / "compile_probe.py"
)
compile_probe = importlib.util.module_from_spec(SPEC)
SPEC.loader.exec_module(compile_probe)


@pytest.mark.slow  # an inductor compile of the default network: 10-20 s on 2 cores
def test_the_compiled_network_gives_the_traced_outputs():
    import torch

    from pipeline.model.mvpnet import MaskEncoder

    threads = torch.get_num_threads()

    forward = MaskEncoder.forward
    out = compile_probe.main(["--variants", "default", "--rounds", "2"])
    assert MaskEncoder.forward is forward  # the probe's uncached forward is put back
    assert torch.get_num_threads() == threads
    res = out["default"]
    assert res["max_abs_diff"] < 1e-5
    assert res["traced_ms"] > 0 and res["compiled_ms"] > 0 and res["traced_over_compiled"] > 0


def test_an_unknown_variant_is_refused():
    with pytest.raises(SystemExit, match="unknown"):
        compile_probe.main(["--variants", "fast"])
