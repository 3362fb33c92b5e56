"""CPU inference speed of the six pose nets and the depth net at 192×640, batch 1, fp32 and bf16.

    .venv/bin/python benchmarks/pose_nets.py [--iters 20] [--warmup 3] [--no-tune-allocator]
    .venv/bin/python benchmarks/pose_nets.py --only trained --checkpoint RUN/checkpoints/best.ckpt

Prints the median ms per pair (torch.inference_mode), the bf16/fp32 relative difference of the output,
one mlf training step (batch 4, forward + backward), the parameter counts, and the ratios against the
targets of this 2-core machine: mlf fp32 ≤ 85 ms (the authors' implementation: ~120 ms), mlf bf16 ≤ 40 ms
with the pose within 2 % of fp32, depth net bf16 ≤ 25 ms.

Numerics: the nets are conditioned like trained ones before timing: residual branches damped (bn2 γ = 0.2),
batch-norm statistics calibrated on a few frames, and for mlf 20 % of every exchangeable half set below
the exchange threshold, so the channel-exchange path really runs. At random init a ResNet is chaotic
(rounding only the input to bf16 moves its fp32 output by 2-4 %); the undamped figure is printed too.
``--checkpoint`` adds the figure that matters in use: a TRAINED pose net (and its depth net) on real
frame pairs of a KITTI-format root, bf16 against fp32, at the checkpoint's own resolution.
"""

from __future__ import annotations

import argparse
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

from fusionvo.models import POSE_NETS, DepthNet, build_pose_net, set_precision, tune_cpu_allocator

HEIGHT, WIDTH = 192, 640
TARGETS_MS = {("mlf", "fp32"): 85.0, ("mlf", "bf16"): 40.0, ("depth net", "bf16"): 25.0}
TARGET_MLF_BF16_REL = 0.02
console = Console(width=130)


WAIT_IDLE_S = 0.0  # --wait-idle
OTHERS: list[float] = []  # other processes' CPU share during each timed block


def _cpu_jiffies() -> tuple[int, int] | None:
    """(busy, total) jiffies of the whole machine from /proc/stat, or None off Linux.

    Busy includes the hypervisor's steal time (CPU taken by other guests).
    """
    try:
        fields = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
    except (OSError, ValueError):
        return None
    return sum(fields) - fields[3] - fields[4], sum(fields)


def _own_cpu_s() -> float:
    t = os.times()
    return t.user + t.system


def others_share(fn: Callable[[], object]) -> tuple[object, float]:
    """Run ``fn``; also return the share of the machine's CPU used by OTHER processes meanwhile."""
    before, own = _cpu_jiffies(), _own_cpu_s()
    result = fn()
    after, own = _cpu_jiffies(), _own_cpu_s() - own
    if before is None or after is None or after[1] == before[1]:
        return result, float("nan")
    hz = os.sysconf("SC_CLK_TCK")
    busy, total = (after[0] - before[0]) / hz, (after[1] - before[1]) / hz
    return result, max(0.0, (busy - own) / total)


def wait_until_idle() -> None:
    """With --wait-idle S: wait (up to S seconds) until other processes use < 10 % of the CPUs."""
    deadline = time.monotonic() + WAIT_IDLE_S
    while time.monotonic() < deadline:
        _, share = others_share(lambda: time.sleep(1.0))
        if not share >= 0.10:
            return


def timings_ms(fn: Callable[[], object], iters: int, warmup: int) -> list[float]:
    wait_until_idle()

    def run() -> list[float]:
        for _ in range(warmup):
            fn()
        times = []
        for _ in range(iters):
            start = time.perf_counter()
            fn()
            times.append(1000 * (time.perf_counter() - start))
        return times

    times, share = others_share(run)
    OTHERS.append(share)
    return times


def median_ms(fn: Callable[[], object], iters: int, warmup: int) -> float:
    return statistics.median(timings_ms(fn, iters, warmup))


def frames(batch: int, seed: int = 0) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    low = torch.rand(batch, 8, HEIGHT // 8, WIDTH // 8, generator=g)
    img = nn.functional.interpolate(low, size=(HEIGHT, WIDTH), mode="bilinear", align_corners=False)
    return img[:, 0:3], img[:, 3:6], img[:, 6:7] * 0.5 + 0.05, img[:, 7:8] * 0.5 + 0.05


def condition(net: nn.Module, run: Callable[[nn.Module], object], damp: bool = True) -> None:
    """Damped residual branches, calibrated BN statistics, some exchanged channels (see module doc)."""
    with torch.no_grad():
        for module in net.modules():
            if damp and hasattr(module, "bn2"):
                for bn in module.bn2.modules():
                    if isinstance(bn, nn.BatchNorm2d):
                        bn.weight.fill_(0.2)
        for scales in getattr(net, "exchangeable_bn_scales", list)():
            scales[: max(1, scales.numel() // 5)] = 0.005
        for module in net.modules():
            if isinstance(module, nn.BatchNorm2d):
                module.reset_running_stats()
                module.momentum = None
        net.train()
        run(net)
    net.eval()


def relative(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a.float() - b.float()).norm() / b.float().norm())


def bench_net(
    label: str, net: nn.Module, run: Callable[[nn.Module], torch.Tensor], iters: int, warmup: int
) -> dict:
    row = {"name": label, "params": sum(p.numel() for p in net.parameters())}
    with torch.inference_mode():
        reference = run(net)
        for precision in ("fp32", "bf16"):
            set_precision(net, precision)
            times = timings_ms(lambda: run(net), iters, warmup)
            row[precision], row[f"{precision} min"] = statistics.median(times), min(times)
            row[f"{precision} others"] = OTHERS[-1]
        row["rel"] = relative(run(net), reference)
    return row


def pose_runner(batch: int = 1) -> Callable[[nn.Module], torch.Tensor]:
    inputs = frames(batch)
    return lambda net: net(*inputs)


def depth_runner(net: nn.Module) -> torch.Tensor:
    return net(frames(1)[0]).disp[0]


def training_step_ms(iters: int, warmup: int, autocast: bool) -> float:
    torch.manual_seed(0)
    net = set_precision(build_pose_net("mlf", height=HEIGHT, width=WIDTH), "fp32").train()
    inputs = frames(4, seed=1)
    optimizer = torch.optim.SGD(net.parameters(), lr=1e-6)

    def step() -> None:
        optimizer.zero_grad(set_to_none=True)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
            loss = net(*inputs).square().sum()
        loss.backward()
        optimizer.step()

    return median_ms(step, max(3, iters // 2), max(1, warmup // 2))


def undamped_mlf_rel() -> float:
    torch.manual_seed(0)
    net = build_pose_net("mlf", height=HEIGHT, width=WIDTH)
    run = pose_runner()
    condition(net, run, damp=False)
    with torch.inference_mode():
        reference = run(net)
        set_precision(net, "bf16")
        return relative(run(net), reference)


def trained_rel(checkpoint: str, root: str, sequence: str, pairs: int = 32) -> dict:
    """bf16 vs fp32 poses of a trained checkpoint on ``pairs`` consecutive frame pairs of ``sequence``."""
    from fusionvo.checkpoint import load_model_checkpoint
    from fusionvo.data.kitti import FrameReader, load_sequence

    depth_net, pose_net, meta = load_model_checkpoint(checkpoint)
    size = (pose_net.height, pose_net.width)
    reader = FrameReader(load_sequence(Path(root), sequence), size)
    step = max(1, (len(reader) - 1) // pairs)
    index = list(range(0, len(reader) - 1, step))[:pairs]
    image = lambda t: torch.from_numpy(reader.image(t)).permute(2, 0, 1).float() / 255  # noqa: E731
    first = torch.stack([image(t) for t in index]).contiguous(memory_format=torch.channels_last)
    second = torch.stack([image(t + 1) for t in index]).contiguous(memory_format=torch.channels_last)

    def poses() -> torch.Tensor:  # per-sample results do not depend on the batch: one call for all pairs
        return pose_net(first, second, depth_net(first).disp[0], depth_net(second).disp[0])

    with torch.inference_mode():
        for net in (depth_net, pose_net):
            set_precision(net, "fp32")
        reference = poses()
        for net in (depth_net, pose_net):
            set_precision(net, "bf16")
        bf16 = poses()
    per_pair = ((bf16 - reference).norm(dim=1) / reference.norm(dim=1)).tolist()
    return {"rel": relative(bf16, reference), "median_pair": statistics.median(per_pair), "pairs": len(index),
            "size": f"{size[0]}x{size[1]}", "fusion": meta["pose_net"].get("name", "?"), "sequence": sequence}


CHILDREN = (*POSE_NETS, "depth_net", "training", "mlf_raw", "trained")
CHECKPOINT: dict[str, str] = {}  # --checkpoint / --data-root / --sequence


def measure(child: str, iters: int, warmup: int) -> dict:
    """One row, measured in this (fresh) process."""
    torch.manual_seed(0)
    if child in POSE_NETS:
        net, run = build_pose_net(child, height=HEIGHT, width=WIDTH), pose_runner()
        condition(net, run)
        return bench_net(child, net, run, iters, warmup)
    if child == "depth_net":
        net = DepthNet()
        condition(net, depth_runner)
        return bench_net("depth net", net, depth_runner, iters, warmup)
    if child == "training":
        fp32 = training_step_ms(iters, warmup, autocast=False)
        bf16 = training_step_ms(iters, warmup, autocast=True)
        return {"fp32": fp32, "bf16": bf16, "others": OTHERS[-2:]}
    if child == "mlf_raw":
        return {"rel": undamped_mlf_rel()}
    if child == "trained":
        return trained_rel(CHECKPOINT["path"], CHECKPOINT["root"], CHECKPOINT["sequence"])
    raise ValueError(f"unknown child {child!r}; valid: {', '.join(CHILDREN)}")


def run_child(child: str, argv: list[str]) -> dict:
    """Each net in its own process, so that no row inherits another's heap or caches."""
    done = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--child", child, *argv],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    if done.returncode != 0:
        raise RuntimeError(f"benchmark child {child!r} failed:\n{done.stderr[-3000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iters", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--no-tune-allocator", action="store_true", help="keep glibc's default malloc")
    parser.add_argument("--size", default="192x640", help="HxW (the targets refer to 192x640)")
    parser.add_argument(
        "--wait-idle", type=float, default=0.0, metavar="S",
        help="before each timing, wait up to S seconds for other processes to leave the CPUs",
    )  # fmt: skip
    parser.add_argument(
        "--only", default=",".join(CHILDREN),
        help=f"comma-separated subset of {','.join(CHILDREN)} (default: all)",
    )  # fmt: skip
    parser.add_argument("--checkpoint", help="a trained fusionvo checkpoint: adds its bf16-vs-fp32 pose difference")
    parser.add_argument("--data-root", default="data/synthetic_96x320", help="KITTI-format root for --checkpoint")
    parser.add_argument("--sequence", default="08", help="sequence of --data-root for --checkpoint")
    parser.add_argument("--child", choices=CHILDREN, help=argparse.SUPPRESS)
    args = parser.parse_args()
    passthrough = ["--iters", str(args.iters), "--warmup", str(args.warmup), "--size", args.size]
    if args.checkpoint:
        if not Path(args.checkpoint).is_file():
            raise SystemExit(f"--checkpoint: no such file {args.checkpoint}")
        passthrough += ["--checkpoint", args.checkpoint, "--data-root", args.data_root, "--sequence", args.sequence]
        CHECKPOINT.update(path=args.checkpoint, root=args.data_root, sequence=args.sequence)
    passthrough += ["--wait-idle", str(args.wait_idle)] + (["--no-tune-allocator"] * args.no_tune_allocator)
    selected = [c for c in args.only.split(",") if c and (c != "trained" or args.checkpoint)]
    for child in selected:
        if child not in CHILDREN:
            raise SystemExit(f"--only: unknown part {child!r}; valid: {', '.join(CHILDREN)}")
    global HEIGHT, WIDTH, WAIT_IDLE_S
    HEIGHT, WIDTH = (int(v) for v in args.size.split("x"))
    WAIT_IDLE_S = args.wait_idle
    tuned = False if args.no_tune_allocator else tune_cpu_allocator()
    if args.child is not None:
        print(json.dumps(measure(args.child, args.iters, args.warmup)))
        return
    console.print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, "
        f"mkldnn {torch.backends.mkldnn.is_available()}, allocator tuned: {tuned}; {HEIGHT}x{WIDTH}, "
        f"batch 1, median of {args.iters} after {args.warmup} warm-up, one process per net"
    )
    load_before = os.getloadavg()[0]
    results = {}
    for child in selected:
        with console.status(f"measuring {child}"):
            results[child] = run_child(child, passthrough)
    rows = [results[name] for name in (*POSE_NETS, "depth_net") if name in results]
    report(rows, results.get("training"), results.get("mlf_raw"), results.get("trained"))
    console.print(
        f"1-min load average before/after: {load_before:.1f} / {os.getloadavg()[0]:.1f} on "
        f"{os.cpu_count()} CPUs (other processes inflate the figures)"
    )


def report(rows: list[dict], train: dict | None, raw: dict | None, trained: dict | None = None) -> None:
    """Print the tables: per-net timings, training step, and the targets that the rows cover."""

    table = Table(title=f"inference, {HEIGHT}x{WIDTH}, batch 1 (ms per pair / per image)")
    columns = ("net", "params", "fp32 ms", "min", "bf16 ms", "min", "fp32/bf16", "bf16 diff", "others' CPU")
    for column in columns:
        table.add_column(column, justify="right")
    for row in rows:
        table.add_row(
            row["name"], f"{row['params'] / 1e6:.2f} M", f"{row['fp32']:.1f}", f"{row['fp32 min']:.1f}",
            f"{row['bf16']:.1f}", f"{row['bf16 min']:.1f}", f"{row['fp32'] / row['bf16']:.2f}x",
            f"{100 * row['rel']:.2f} %", f"{100 * row['fp32 others']:.0f}/{100 * row['bf16 others']:.0f} %",
        )  # fmt: skip
    console.print(table)
    console.print("parameter counts: " + ", ".join(f"{row['name']} {row['params']:,}" for row in rows))
    if train is not None:
        others = "/".join(f"{100 * v:.0f}" for v in train["others"])
        console.print(
            f"mlf training step, batch 4 (forward+backward+SGD): fp32 {train['fp32']:.0f} ms, "
            f"bf16 autocast {train['bf16']:.0f} ms (others' CPU {others} %)"
        )
    if raw is not None:
        console.print(
            f"mlf bf16 vs fp32 at random init (no damping): {100 * raw['rel']:.2f} % (chaotic, see doc)"
        )

    if trained is not None:
        console.print(
            f"trained {trained['fusion']} ({trained['size']}, {trained['pairs']} pairs of sequence "
            f"{trained['sequence']}), bf16 vs fp32 poses: {100 * trained['rel']:.2f} % overall, "
            f"median per pair {100 * trained['median_pair']:.2f} % (target {100 * TARGET_MLF_BF16_REL:.0f} %)"
        )
    by_name = {row["name"]: row for row in rows}
    targets = Table(title="targets (ratio = measured / target; ≤ 1 meets it)")
    for column in ("figure", "measured", "target", "ratio", "met"):
        targets.add_column(column, justify="right")
    for (name, precision), target in TARGETS_MS.items():
        if name not in by_name:
            continue
        measured = by_name[name][precision]
        met = "yes" if measured <= target else "NO"
        targets.add_row(
            f"{name} {precision} ms", f"{measured:.1f}", f"{target:.0f}", f"{measured / target:.2f}", met
        )
    if "mlf" in by_name:
        rel = by_name["mlf"]["rel"]
        met = "yes" if rel <= TARGET_MLF_BF16_REL else "NO"
        target_rel = f"{100 * TARGET_MLF_BF16_REL:.0f} %"
        ratio = f"{rel / TARGET_MLF_BF16_REL:.2f}"
        targets.add_row("mlf bf16 pose rel. diff", f"{100 * rel:.2f} %", target_rel, ratio, met)
        authors = by_name["mlf"]["fp32"]
        targets.add_row("mlf fp32 vs authors' ~120 ms", f"{authors:.1f}", "120", f"{authors / 120:.2f}", "")
    console.print(targets)


if __name__ == "__main__":
    main()
