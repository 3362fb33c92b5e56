"""CPU inference per frame pair, mlf pose net + depth net: plain modules vs frozen vs torch.compile.

    .venv/bin/python benchmarks/pose_inference.py [--path plain|frozen|compile|all] [--iters 10]
        [--warmup 2] [--sizes 64x192,192x640] [--precisions fp32,autocast,bf16] [--batch 1]

One pair = the depth net on one frame + the mlf pose net on one pair (``--batch`` pairs per call,
figures per pair): what ``fusionvo.odometry`` spends per pair, the depth net running once per frame.

Paths (``--path``, default all three in one run):
  plain    the modules as trained, eval mode (what validation and the test stage run)
  frozen   ``fusionvo.models.freeze`` copies: batch norms folded into the convs, exchanges fixed
  compile  ``torch.compile`` of the frozen copies (the first calls compile: not timed)

Precisions: ``fp32`` (channels-last fp32 weights), ``autocast`` (the same weights under
``torch.autocast("cpu", bfloat16)``: what a ``bf16-mixed`` test stage runs), ``bf16`` (channels-last
bf16 weights, ``set_precision(net, "bf16")``: ``fusionvo.odometry precision=bf16``).

Every (path, precision) of one size is timed round-robin in one process (one child process per size):
a change of load on a busy machine then hits every variant alike, so the ratios to ``plain`` (same size
and precision) hold better than the absolute figures. ``diff``: relative L2 difference of the pose
vector to ``plain`` of the same precision. The nets are conditioned as trained ones: residual branches
damped, batch-norm statistics calibrated, 20 % of every exchangeable half of channels exchanged.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch
import torch.nn as nn
from rich.console import Console
from rich.table import Table

from fusionvo.models import DepthNet, build_pose_net, freeze, set_precision, tune_cpu_allocator
from pose_nets import others_share  # sibling script: the CPU share of other processes

PATHS = ("plain", "frozen", "compile")
PRECISIONS = ("fp32", "autocast", "bf16")
console = Console(width=120)


def frames(batch: int, height: int, width: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Smooth random images ``(batch, 3, H, W)`` in [0, 1]: the targets and the sources of the pairs."""
    g = torch.Generator().manual_seed(seed)
    low = torch.rand(batch, 6, height // 8, width // 8, generator=g)
    img = nn.functional.interpolate(low, size=(height, width), mode="bilinear", align_corners=False)
    return img[:, :3].contiguous(), img[:, 3:].contiguous()


def condition(depth_net: nn.Module, pose_net: nn.Module, height: int, width: int) -> None:
    """Damped residual branches, calibrated BN statistics, some exchanged channels (see module doc)."""
    with torch.no_grad():
        for net in (depth_net, pose_net):
            for module in net.modules():
                if hasattr(module, "bn2"):
                    for bn in module.bn2.modules():
                        if isinstance(bn, nn.BatchNorm2d):
                            bn.weight.fill_(0.2)
            for module in net.modules():
                if isinstance(module, nn.BatchNorm2d):
                    module.reset_running_stats()
                    module.momentum = None
        for scales in pose_net.exchangeable_bn_scales():
            scales[: max(1, scales.numel() // 5)] = 0.005
        for seed in range(2):
            target, source = frames(2, height, width, seed=10 + seed)
            disp = depth_net.train()(torch.cat([target, source])).disp[0]
            pose_net.train()(target, source, disp[:2], disp[2:])
    depth_net.eval()
    pose_net.eval()


def pair_runner(depth_net: nn.Module, pose_net: nn.Module, precision: str, batch: int, height: int, width: int
                ) -> Callable[[], torch.Tensor]:  # fmt: skip
    """One call: the depth net on ``batch`` frames, the pose net on ``batch`` pairs; returns the poses."""
    target, source = frames(batch, height, width)
    disp_target = torch.full((batch, 1, height, width), 0.3)  # the previous batch's disparity, as in odometry

    def run() -> torch.Tensor:
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "autocast"):
            disp = depth_net(source).disp[0]
            return pose_net(target, source, disp_target, disp)

    return run


def build_variants(paths: list[str], precisions: list[str], batch: int, height: int, width: int
                   ) -> dict[tuple[str, str], Callable[[], torch.Tensor]]:  # fmt: skip
    torch.manual_seed(0)
    depth_net, pose_net = DepthNet(), build_pose_net("mlf", height=height, width=width)
    condition(depth_net, pose_net, height, width)
    variants = {}
    for precision in precisions:
        weights = "bf16" if precision == "bf16" else "fp32"
        plain = [set_precision(copy.deepcopy(net), weights).eval() for net in (depth_net, pose_net)]
        frozen = [freeze(net) for net in plain]
        for path in paths:
            nets = {"plain": plain, "frozen": frozen}.get(path) or [torch.compile(net) for net in frozen]
            variants[(path, precision)] = pair_runner(*nets, precision, batch, height, width)
    return variants


def measure(size: str, paths: list[str], precisions: list[str], batch: int, iters: int, warmup: int) -> dict:
    """Every variant of one size, timed round-robin in this (fresh) process."""
    height, width = (int(v) for v in size.split("x"))
    variants = build_variants(paths, precisions, batch, height, width)
    outputs, warm_s = {}, {}
    for key, run in variants.items():
        start = time.perf_counter()
        outputs[key] = run()  # the first calls compile (path compile)
        for _ in range(warmup):
            run()
        warm_s[key] = time.perf_counter() - start
    times: dict[tuple[str, str], list[float]] = {key: [] for key in variants}

    def timed() -> None:
        for _ in range(iters):
            for key, run in variants.items():
                start = time.perf_counter()
                run()
                times[key].append(1000 * (time.perf_counter() - start) / batch)

    _, others = others_share(timed)
    rows = []
    for (path, precision), ms in times.items():
        ref = outputs.get(("plain", precision))
        diff = float((outputs[(path, precision)] - ref).norm() / ref.norm()) if ref is not None else float("nan")
        rows.append({"path": path, "precision": precision, "median": statistics.median(ms), "min": min(ms),
                     "warm_s": warm_s[(path, precision)], "diff": diff})
    return {"size": size, "rows": rows, "others": others}


def report(result: dict, iters: int, batch: int) -> None:
    table = Table(title=f"{result['size']}, batch {batch}: ms per pair (depth net on a frame + mlf on a pair), "
                        f"median of {iters}")  # fmt: skip
    for column in ("precision", "path", "median ms", "min ms", "/ plain", "/ frozen", "diff", "warm-up s"):
        table.add_column(column, justify="right")
    by_key = {(r["path"], r["precision"]): r for r in result["rows"]}
    for row in result["rows"]:
        plain = by_key.get(("plain", row["precision"]))
        frozen = by_key.get(("frozen", row["precision"]))
        table.add_row(
            row["precision"], row["path"], f"{row['median']:.1f}", f"{row['min']:.1f}",
            f"{row['median'] / plain['median']:.2f}" if plain else "-",
            f"{row['median'] / frozen['median']:.2f}" if frozen else "-",
            f"{row['diff']:.1e}", f"{row['warm_s']:.1f}",
        )  # fmt: skip
    console.print(table)
    console.print(f"other processes used {100 * result['others']:.0f} % of the CPUs while timing")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--path", default="all", choices=[*PATHS, "all"])
    parser.add_argument("--sizes", default="64x192,192x640", help="comma-separated HxW")
    parser.add_argument("--precisions", default=",".join(PRECISIONS), help=f"comma-separated of {PRECISIONS}")
    parser.add_argument("--batch", type=int, default=1, help="pairs per call")
    parser.add_argument("--iters", type=int, default=10)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--no-tune-allocator", action="store_true", help="keep glibc's default malloc")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    paths = list(PATHS) if args.path == "all" else ["plain", args.path] if args.path != "plain" else ["plain"]
    precisions = [p for p in args.precisions.split(",") if p]
    for precision in precisions:
        if precision not in PRECISIONS:
            raise SystemExit(f"--precisions: unknown {precision!r}; valid: {', '.join(PRECISIONS)}")
    tuned = False if args.no_tune_allocator else tune_cpu_allocator()
    if args.child is not None:
        print(json.dumps(measure(args.child, paths, precisions, args.batch, args.iters, args.warmup)))
        return
    console.print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, allocator tuned: {tuned}; paths "
        f"{', '.join(paths)}; {args.iters} round-robin iterations after {args.warmup} warm-up, one process per size"
    )
    load_before = os.getloadavg()[0]
    argv = ["--path", args.path, "--precisions", ",".join(precisions), "--batch", str(args.batch),
            "--iters", str(args.iters), "--warmup", str(args.warmup)] + ["--no-tune-allocator"] * args.no_tune_allocator
    for size in args.sizes.split(","):
        with console.status(f"measuring {size}"):
            done = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", size, *argv],
                                  capture_output=True, text=True, check=False)  # fmt: skip
        if done.returncode != 0:
            raise SystemExit(f"benchmark child {size} failed:\n{done.stderr[-3000:]}")
        report(json.loads(done.stdout.strip().splitlines()[-1]), args.iters, args.batch)
    console.print(
        f"1-min load average before/after: {load_before:.1f} / {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs"
    )


if __name__ == "__main__":
    main()
