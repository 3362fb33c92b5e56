"""ONNX Runtime against PyTorch eager on the CPU, fp32: ms per pair of the exported mlf pose net at 192x640.

    .venv/bin/python benchmarks/export_speed.py [--size 192x640] [--iters 20] [--warmup 3] [--batch 1]
        [--threads N] [--depth] [--make-train]

The mlf pose net (conf/fusion/mlf.yaml's settings; ``--make-train``: make train's, antisymmetric with
per-pair RGB standardisation, twice the trunk passes) is exported with ``fusionvo.export`` (the graph
``python -m fusionvo.export`` writes) and timed, one pair per call (``--batch`` pairs per call, figures
per pair), as

  eager    the module as trained, eval mode, ``torch.inference_mode`` (what ``fusionvo.odometry`` runs)
  frozen   its ``fusionvo.models.freeze`` copy in eager mode (what the graph holds: batch norms folded)
  onnx     the exported graph in ONNX Runtime (CPU execution provider, all graph optimisations)

round-robin in one process (a change of load hits every variant alike), the median of ``--iters`` after
``--warmup`` calls each; torch and ONNX Runtime both get ``--threads`` intra-op threads (default: the
machine's cores). ``--depth`` adds the depth net (ms per frame; odometry runs it once per frame). The nets
are conditioned as trained ones (``benchmarks/pose_inference.py``: residual branches damped, batch-norm
statistics calibrated, 20 % of every exchangeable half of channels exchanged). ``diff``: the largest
``|output − eager|`` over the timed inputs.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import torch
from rich.console import Console
from rich.table import Table

from fusionvo.checkpoint import build_checkpoint_meta
from fusionvo.export import example_inputs, export_graph, graph_runner, pose_input_names
from fusionvo.models import DepthNet, build_pose_net, freeze, tune_cpu_allocator
from pose_inference import condition  # sibling script: nets conditioned as trained ones
from pose_nets import others_share  # sibling script: the CPU share of other processes

console = Console(width=120)
MAKE_TRAIN = {"antisymmetric": True, "normalize_rgb": "per_pair"}  # conf/experiment/synthetic_quick.yaml


def variants(net: torch.nn.Module, path: Path, threads: int) -> dict[str, Callable[[dict], list[torch.Tensor]]]:
    """The three ways to run ``net`` (see the module doc): inputs by name → outputs."""
    frozen = freeze(net)
    onnx = graph_runner(path, "onnx", threads)

    def eager_of(module: torch.nn.Module) -> Callable[[dict], list[torch.Tensor]]:
        def run(inputs: dict) -> list[torch.Tensor]:
            with torch.inference_mode():
                out = module(*inputs.values())
            return list(out.disp) if hasattr(out, "disp") else [out]

        return run

    return {"eager": eager_of(net), "frozen": eager_of(frozen), "onnx": onnx}


def measure(runs: dict[str, Callable], inputs: dict, iters: int, warmup: int, per: int) -> dict[str, dict]:
    """Median / min ms per item of each variant, timed round-robin, and its largest difference to eager."""
    outputs = {name: run(inputs) for name, run in runs.items()}
    for _ in range(warmup):
        for run in runs.values():
            run(inputs)
    times: dict[str, list[float]] = {name: [] for name in runs}

    def timed() -> None:
        for _ in range(iters):
            for name, run in runs.items():
                start = time.perf_counter()
                run(inputs)
                times[name].append(1000 * (time.perf_counter() - start) / per)

    _, others = others_share(timed)
    reference = outputs["eager"]
    return {name: {"median": statistics.median(ms), "min": min(ms), "others": others,
                   "diff": max(float((o - r).abs().max()) for o, r in zip(outputs[name], reference))}
            for name, ms in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="192x640", help="HxW")
    parser.add_argument("--iters", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--batch", type=int, default=1, help="pairs (frames) per call")
    parser.add_argument("--threads", type=int, default=os.cpu_count(), help="intra-op threads (default: cores)")
    parser.add_argument("--depth", action="store_true", help="also time the depth net (per frame)")
    parser.add_argument("--make-train", action="store_true", help="the pose net of make train (antisymmetric)")
    args = parser.parse_args()
    height, width = (int(v) for v in args.size.split("x"))
    torch.set_num_threads(args.threads)
    tuned = tune_cpu_allocator()  # what fusionvo.odometry does
    torch.manual_seed(0)
    depth_net, pose_net = DepthNet(), build_pose_net("mlf", height=height, width=width,
                                                      **(MAKE_TRAIN if args.make_train else {}))
    condition(depth_net, pose_net, height, width)
    meta = build_checkpoint_meta("mlf", pose_net.init_kwargs, depth_net.init_kwargs, image_size=(height, width))
    import onnxruntime

    console.print(f"torch {torch.__version__}, onnxruntime {onnxruntime.__version__}, {args.threads} threads "
                  f"(torch and ONNX Runtime), allocator tuned: {tuned}; {args.size}, batch {args.batch}, "
                  f"median of {args.iters} round-robin calls after {args.warmup} warm-up; mlf "
                  f"{'as make train (antisymmetric, per-pair RGB)' if args.make_train else 'as conf/fusion/mlf.yaml'}")
    load_before = os.getloadavg()[0]
    table = Table(title=f"{args.size} fp32 CPU: ms per {'pair' if args.batch == 1 else 'pair (frame)'}")
    for column in ("net", "path", "median ms", "min ms", "/ eager", "diff", "others' CPU"):
        table.add_column(column, justify="right")
    nets = [("pose", pose_net, pose_input_names(pose_net))] + [("depth", depth_net, ("image",))] * args.depth
    with tempfile.TemporaryDirectory() as tmp:
        for kind, net, names in nets:
            with console.status(f"exporting the {kind} net"):
                start = time.perf_counter()
                path = export_graph(kind, depth_net, pose_net, meta, Path(tmp) / f"{kind}.onnx", verify=False).path
                export_s = time.perf_counter() - start
            inputs = example_inputs(names, args.batch, (height, width), seed=1)
            with console.status(f"timing the {kind} net"):
                rows = measure(variants(net, path, args.threads), inputs, args.iters, args.warmup, args.batch)
            label = f"mlf {kind}" if kind == "pose" else "depth net"
            for name, row in rows.items():
                table.add_row(label, name, f"{row['median']:.1f}", f"{row['min']:.1f}",
                              f"{row['median'] / rows['eager']['median']:.2f}", f"{row['diff']:.1e}",
                              f"{100 * row['others']:.0f} %")
            console.print(f"{kind} net exported in {export_s:.1f} s")
    console.print(table)
    console.print(f"1-min load average before/after: {load_before:.1f} / {os.getloadavg()[0]:.1f} "
                  f"on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
