"""Would ``torch.compile`` beat the frozen TorchScript trace at a batch-1 decision?

Builds the configured network (random weights: the time does not depend on them), makes its
inference copy, traces it as ``load_model`` does (``pipeline.model.traced.trace_decision``),
and compiles the same copy with inductor (``torch.compile(dynamic=False)``) in each
``--variants``:

- ``default``: inductor as shipped;
- ``freezing``: ``torch._inductor.config.freezing`` (weights folded in as constants, oneDNN's
  packed layouts);
- ``cpp_wrapper``: ``freezing`` plus ``cpp_wrapper`` (the kernels called from C++, not Python).

The mask encoder caches its position embedding behind a Python comparison that ``torch._dynamo``
cannot trace (a graph break, then a recompilation per call); the probe computes the embedding
once and compiles a forward without the cache, so the whole network is one graph. FPS and the
ball query run as the trace's custom ops. On one intra-op thread, as a decision runs, each round
times the trace and the compiled network on the same eight synthetic inputs, in alternating
order. Prints JSON: compile seconds, the largest output difference from the trace, the medians
of each path's ms per forward and of the per-round ratio ``traced_over_compiled`` (above 1:
compiling pays).

    python scripts/compile_probe.py --params params.yaml
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

VARIANTS = ("default", "freezing", "cpp_wrapper")


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--params", default="params.yaml")
    ap.add_argument("--variants", default=",".join(VARIANTS), help=f"of {', '.join(VARIANTS)}")
    ap.add_argument("--rounds", type=int, default=20)
    args = ap.parse_args(argv)
    variants = [v for v in args.variants.split(",") if v]
    unknown = sorted(set(variants) - set(VARIANTS))
    if unknown:
        raise SystemExit(f"--variants: unknown {unknown}; choose from {', '.join(VARIANTS)}")

    from pipeline.isa import pin_isa

    pin_isa()
    import torch
    import torch._inductor.config as inductor

    from pipeline.config import load_params
    from pipeline.model import traced as T
    from pipeline.model.mvpnet import MaskEncoder, build_model

    params = load_params(args.params)
    cfg, size, n = params.model, params.samples.mask_size, params.samples.n_points
    torch.manual_seed(0)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as a decision runs (pipeline.inference.forward_one)
    net = build_model(cfg).eval().for_inference()
    trace = T.trace_decision(net, size, n, cfg.needs_pose, cfg.privileged_pose).module
    wrapped = T._Tensors(net, cfg.needs_pose, cfg.privileged_pose).eval()

    def inputs(seed: int) -> tuple:
        mask, points, q, rel = T.observation(size, n, seed)
        return (
            (mask, points)
            + ((q,) if cfg.needs_pose else ())
            + ((rel,) if cfg.privileged_pose else ())
        )

    def uncached(self, mask):  # MaskEncoder.forward with the embedding computed beforehand
        if self.channels_last:
            mask = mask.contiguous(memory_format=torch.channels_last)
        f = self.backbone.features(mask)
        return self.proj(f.flatten(2).transpose(1, 2)) + self._pos[1]

    xs = [inputs(s) for s in range(1, 9)]
    out: dict = {"torch": torch.__version__}
    with torch.no_grad(), T.index_ops_traceable():
        wrapped(*xs[0])  # fills the embedding cache
        cached_forward = MaskEncoder.forward
        MaskEncoder.forward = uncached
        try:
            for v in variants:
                torch._dynamo.reset()
                inductor.freezing = v in ("freezing", "cpp_wrapper")
                inductor.cpp_wrapper = v == "cpp_wrapper"
                t = time.perf_counter()
                comp = torch.compile(wrapped, dynamic=False)
                comp(*inputs(0))
                res = {"compile_s": round(time.perf_counter() - t, 1)}
                res["max_abs_diff"] = max(
                    float((a - b).abs().max())
                    for x in xs
                    for a, b in zip(trace(*x), comp(*x), strict=True)
                )
                per: dict[str, list[float]] = {"traced": [], "compiled": []}
                ratio = []
                for r in range(args.rounds):
                    order = ("traced", "compiled") if r % 2 == 0 else ("compiled", "traced")
                    now = {}
                    for name in order:
                        f = trace if name == "traced" else comp
                        t = time.perf_counter()
                        for x in xs:
                            f(*x)
                        now[name] = (time.perf_counter() - t) / len(xs)
                        per[name].append(now[name])
                    ratio.append(now["traced"] / now["compiled"])
                res["traced_ms"] = round(1e3 * statistics.median(per["traced"]), 2)
                res["compiled_ms"] = round(1e3 * statistics.median(per["compiled"]), 2)
                res["traced_over_compiled"] = round(statistics.median(ratio), 3)
                out[v] = res
        finally:
            MaskEncoder.forward = cached_forward
            inductor.freezing = inductor.cpp_wrapper = False
            torch.set_num_threads(threads)
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
