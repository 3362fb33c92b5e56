"""Training throughput: samples/s of one full training step per fusion, size and precision (CPU).

A step is what ``fusionvo.train`` runs per batch: the system built from conf/train.yaml
(``fusionvo.builders.build_system``), a Lightning ``Trainer.fit`` iteration on batch-4 snippets of
3 frames: depth net on 12 frames, pose net on 8 pairs, the self-supervised loss with warping,
backward and the Adam step. fp32 is ``precision=32-true``; bf16 is Lightning's ``bf16-mixed``,
i.e. ``torch.autocast("cpu", dtype=torch.bfloat16)``. Every configuration runs in its own
subprocess so its peak memory (``ru_maxrss``) is its own.

    python benchmarks/train_throughput.py                               # the whole matrix (slow)
    python benchmarks/train_throughput.py --fusions mlf --steps 3       # mlf at both sizes, fp32 + bf16
    python benchmarks/train_throughput.py --fusions mlf --allocator both   # + glibc's default allocator, ratio
    python benchmarks/train_throughput.py --fusions mlf --loss both        # + the reference loss, in this run

Each figure is the median over the timed steps, after 2 untimed ones: on this VM the second step is
still 2-3x the steady one (the memory it first touches faults in slowly), and a mean over few steps
that includes it misstates the throughput of a run of hundreds of steps.

The children build the allocator setting as ``fusionvo.train`` does (``tune_cpu_allocator: true``
in conf/train.yaml); ``--allocator default`` measures glibc's own.

Reference (this machine, the authors' multi-layer pose net + Monodepth2 depth net with a trivial
loss, no warping): 7.7 s per batch-4 step at 192x640 in fp32, 4.8 s under bf16 autocast, 0.95 s
at 64x192 in fp32. Target for ``mlf``: fp32 no slower than the reference, bf16-mixed at most
0.6x the fp32 reference. ``--loss trivial`` runs that reference loss (no warping) on this project's
own nets in the same run, so the cost of the real loss reads as a ratio free of the machine's noise.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FUSIONS = ("rgb", "depth", "early", "late", "middle", "mlf")
PRECISIONS = {"fp32": "32-true", "bf16": "bf16-mixed"}
BATCH = 4
# seconds per batch-4 step of the authors' nets with a trivial loss: (H, W) -> {precision: s}
REFERENCE_S = {(192, 640): {"fp32": 7.7, "bf16": 4.8}, (64, 192): {"fp32": 0.95}}
BF16_TARGET_RATIO = 0.6  # bf16-mixed step / the authors' fp32 reference step (issue 5)
IN_RUN_BF16_TARGET = 0.5  # bf16-mixed real-loss step / our own fp32 trivial-loss step, same run (issue 13)
LOSS_COST_TARGET = 1.15  # real / trivial loss step, both bf16-mixed (issue 13)
ALLOCATORS = ("tuned", "default")
LOSSES = ("real", "trivial")
# model.compile settings (--compile): what the training step runs through torch.compile
COMPILE = {"off": "false", "loss": "[loss]", "nets": "[depth_net,pose_net]", "all": "true"}


def parse_size(text: str) -> tuple[int, int]:
    """``"192x640"`` -> ``(192, 640)``; both divisible by 32."""
    try:
        height, width = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size {text!r}: expected HxW, e.g. 192x640") from None
    if height <= 0 or width <= 0 or height % 32 or width % 32:
        raise argparse.ArgumentTypeError(f"size {text!r}: H and W must be positive multiples of 32")
    return height, width


def parse_list(choices: tuple[str, ...] | list[str]):
    def parse(text: str) -> list[str]:
        values = [v.strip() for v in text.split(",") if v.strip()]
        bad = [v for v in values if v not in choices]
        if bad or not values:
            raise argparse.ArgumentTypeError(f"{text!r}: expected a comma list of {', '.join(choices)}")
        return values

    return parse


# ------------------------------------------------------------------------------------------ child


def build_system(fusion: str, height: int, width: int, extra: tuple[str, ...] = ()):
    """The training system exactly as ``fusionvo.train`` builds it for ``fusion`` at ``height x width``,
    with ``extra`` config overrides (e.g. ``tune_cpu_allocator=false``)."""
    from hydra import compose, initialize_config_dir

    from fusionvo.builders import build_system as build
    from fusionvo.builders import configure_cpu_allocator

    overrides = [f"fusion={fusion}", f"data.height={height}", f"data.width={width}",
                 "callbacks.image_panels=null", *extra]
    with initialize_config_dir(config_dir=str(REPO / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=overrides)
    configure_cpu_allocator(cfg)  # as fusionvo.train does
    return build(cfg), bool(cfg.trainer.get("deterministic", False))


def snippet_batches(height: int, width: int, num_scales: int, batch: int = BATCH):
    """A dataset yielding one fixed train batch (``frames``, ``frames_aug``, ``K``, ``pyramid``)."""
    import torch
    from torch.utils.data import Dataset

    from fusionvo.data.augment import build_pyramid

    generator = torch.Generator().manual_seed(0)
    # smooth random images (a blurred noise field), so SSIM and the auto-mask see texture, not noise
    coarse = torch.rand(batch * 3, 3, height // 8, width // 8, generator=generator)
    frames = torch.nn.functional.interpolate(coarse, size=(height, width), mode="bilinear", align_corners=False)
    frames = frames.view(batch, 3, 3, height, width)
    K = torch.tensor([[0.58 * width, 0.0, 0.5 * width], [0.0, 1.92 * height, 0.5 * height], [0.0, 0.0, 1.0]])

    class Fixed(Dataset):
        def __len__(self) -> int:
            return 1 << 20

        def __getitem__(self, index: int) -> dict:
            # the pyramid is built per batch, as the datamodule does in on_after_batch_transfer
            return {"frames": frames, "frames_aug": frames, "K": K.expand(batch, 3, 3).clone(),
                    "pyramid": build_pyramid(frames, num_scales)}

    return Fixed()


def trivial_loss(loss):
    """The issue's reference loss on the same nets: no warping, no SSIM; a mean of the disparities and
    pose entries, so depth and pose nets still get a backward."""
    import torch

    from fusionvo.losses import LossOutput

    class TrivialLoss(type(loss)):
        def forward(self, target, sources, target_disps, source_disps, poses, K, target_pyramid=None, bn_scales=()):
            disps = [*target_disps, *(d for per_source in source_disps for d in per_source)]
            total = sum(d.float().mean() for d in disps) + sum(p[:, :3, :].abs().mean() for p in poses)
            zero = total.new_zeros(())
            return LossOutput(total=total, photometric=zero, geometric=zero, smoothness=zero, regulariser=zero,
                              warped=[s.detach() for s in sources], automask=torch.ones_like(target[:, :1]))

    loss.__class__ = TrivialLoss
    return loss


def run_child(fusion: str, height: int, width: int, precision: str, steps: int, warmup: int,
              loss: str = "real", batch: int = BATCH, accelerator: str = "cpu",
              overrides: tuple[str, ...] = ()) -> dict:
    """Time ``steps`` training iterations after ``warmup`` ones; returns the figures as a dict.

    ``accelerator="gpu"`` (benchmarks/gpu_check.py) times on CUDA, synchronising at every step end,
    and adds the peak GPU memory.
    """
    import lightning.pytorch as pl
    import torch
    from torch.utils.data import DataLoader

    torch.manual_seed(0)
    system, deterministic = build_system(fusion, height, width, overrides)
    cuda = accelerator == "gpu"
    if cuda:
        torch.cuda.reset_peak_memory_stats()
    if loss == "trivial":
        trivial_loss(system.loss)
    ends: list[tuple[float, float]] = []  # (wall, process CPU time) at the end of every iteration
    fit_start = time.perf_counter()

    class StepTimer(pl.Callback):
        def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
            if cuda:
                torch.cuda.synchronize()  # kernels run asynchronously: time them, not their launch
            ends.append((time.perf_counter(), time.process_time()))

    trainer = pl.Trainer(
        accelerator=accelerator, devices=1, precision=PRECISIONS[precision], max_steps=warmup + steps, max_epochs=-1,
        logger=False, enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
        limit_val_batches=0, num_sanity_val_steps=0, callbacks=[StepTimer()],
        # on CUDA as conf/trainer/gpu.yaml: cuDNN autotuning, no deterministic kernels
        deterministic=deterministic and not cuda, benchmark=True if cuda else None,
    )
    loader = DataLoader(snippet_batches(height, width, system.loss.num_scales, batch), batch_size=None, num_workers=0)
    trainer.fit(system, train_dataloaders=loader)
    # iteration k = from the end of iteration k-1 to its own end: fetch, forward, loss, backward, step
    pairs = list(zip(ends[warmup - 1:-1], ends[warmup:]))
    durations = [b[0] - a[0] for a, b in pairs]
    # CPU seconds (all threads) per step: what the step costs whatever else shares the machine
    cpu_seconds = sum(b[1] - a[1] for a, b in pairs) / len(pairs)
    seconds = statistics.median(durations)  # robust to the odd step another process slows down
    peak_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    return {
        "fusion": fusion, "loss": loss, "height": height, "width": width, "precision": precision,
        "steps": len(durations), "first_step_s": ends[0][0] - fit_start,
        "seconds_per_step": seconds, "mean_seconds_per_step": sum(durations) / len(durations),
        "min_seconds_per_step": min(durations), "samples_per_s": batch / seconds, "batch": batch,
        "cpu_seconds_per_step": cpu_seconds, "durations": [round(d, 3) for d in durations],
        "peak_rss_mib": peak_kib / 1024.0, "threads": torch.get_num_threads(),
        **({"peak_gpu_mib": torch.cuda.max_memory_allocated() / 2**20,
            "device": torch.cuda.get_device_name()} if cuda else {}),
    }


# ----------------------------------------------------------------------------------------- parent


def run_configuration(fusion: str, size: tuple[int, int], precision: str, steps: int, warmup: int,
                      timeout: float, allocator: str = "tuned", loss: str = "real", compiled: str = "off") -> dict:
    cmd = [sys.executable, __file__, "--child", fusion, f"{size[0]}x{size[1]}", precision, str(steps), str(warmup),
           allocator, loss, compiled]
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env, cwd=REPO)
    lines = [line for line in done.stdout.splitlines() if line.startswith("{")]
    if done.returncode != 0 or not lines:
        tail = (done.stderr or done.stdout)[-2000:]
        raise RuntimeError(f"configuration {fusion} {size} {precision} ({loss} loss) failed ({done.returncode}):\n{tail}")
    return {**json.loads(lines[-1]), "allocator": allocator}


def ratio_text(seconds: float, reference: float | None) -> str:
    return "—" if reference is None else f"{seconds / reference:.2f}x"


def verdict(result: dict) -> str:
    """Whether an ``mlf`` figure meets its target (other fusions have none)."""
    ref = REFERENCE_S.get((result["height"], result["width"]), {}).get("fp32")
    if result["fusion"] != "mlf" or result["loss"] != "real" or ref is None:
        return ""
    limit = ref if result["precision"] == "fp32" else BF16_TARGET_RATIO * ref
    ok = result["seconds_per_step"] <= limit
    return f"{'met' if ok else 'MISSED'} (≤ {limit:.2f} s)"


def ratio_lines(results: list[dict]) -> list[str]:
    """The in-run ratios: bf16/fp32, tuned/default allocator, compiled/eager, real/trivial loss."""
    seconds = {(r["fusion"], r["loss"], r["compile"], r["height"], r["width"], r["allocator"], r["precision"]):
               r["seconds_per_step"] for r in results}
    lines = []
    for (fusion, loss, comp, h, w, allocator, precision), value in seconds.items():
        name = f"{fusion} {h}x{w} {loss} loss, compile {comp} ({allocator} allocator)"
        if precision == "bf16" and (fp32 := seconds.get((fusion, loss, comp, h, w, allocator, "fp32"))):
            lines.append(f"{name}: bf16-mixed / fp32 = {value / fp32:.2f}")
        if allocator == "tuned" and (default := seconds.get((fusion, loss, comp, h, w, "default", precision))):
            lines.append(f"{name} {precision}: tuned / default allocator = {value / default:.2f}")
        if comp != "off" and (eager := seconds.get((fusion, loss, "off", h, w, allocator, precision))):
            lines.append(f"{name} {precision}: compiled / eager = {value / eager:.2f}")
        if loss != "real" or not (trivial := seconds.get((fusion, "trivial", "off", h, w, allocator, "fp32"))):
            continue
        limit = 1.0 if precision == "fp32" else IN_RUN_BF16_TARGET
        line = (f"{name} {precision}, in-run reference: real loss / trivial-loss fp32 step = {value / trivial:.2f} "
                f"(target ≤ {limit:.2f})")
        same = seconds.get((fusion, "trivial", "off", h, w, allocator, precision))
        if same is not None and precision != "fp32":
            line += f"; real / trivial at {precision} = {value / same:.2f} (target ≤ {LOSS_COST_TARGET:.2f})"
        lines.append(line)
    return lines


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fusions", type=parse_list(FUSIONS), default=list(FUSIONS))
    parser.add_argument("--sizes", type=lambda t: [parse_size(s) for s in t.split(",")],
                        default=[(64, 192), (192, 640)], help="comma list of HxW (default 64x192,192x640)")
    parser.add_argument("--steps", type=int, default=3, help="timed steps per configuration")
    parser.add_argument("--warmup", type=int, default=2,
                        help="untimed steps first: oneDNN primitives, Adam's state and the heap's growth. The 2nd "
                             "step still runs 2-3x the steady one on this VM (its new pages fault in slowly), "
                             "hence 2")
    parser.add_argument("--precision", type=parse_list(tuple(PRECISIONS)), default=list(PRECISIONS),
                        help="comma list of fp32,bf16")
    parser.add_argument("--timeout", type=float, default=1800.0, help="seconds per configuration")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    parser.add_argument("--allocator", choices=(*ALLOCATORS, "both"), default="tuned",
                        help="tuned: glibc keeps freed memory, as fusionvo.train does by default "
                             "(tune_cpu_allocator=true); default: glibc's own; both: each, and their ratio")
    parser.add_argument("--loss", choices=(*LOSSES, "both"), default="real",
                        help="real: the self-supervised loss; trivial: the issue's reference (a mean of the "
                             "outputs, no warping) on the same nets, measured in this run; both: each, and "
                             "their ratio")
    parser.add_argument("--compile", type=parse_list(tuple(COMPILE)), default=["off"],
                        help="comma list of off,loss,nets,all: model.compile for the real loss (the trivial "
                             "loss runs uncompiled); the first step's time (compiling included) is printed")
    parser.add_argument("--child", nargs=8,
                        metavar=("FUSION", "HxW", "PRECISION", "STEPS", "WARMUP", "ALLOCATOR", "LOSS", "COMPILE"),
                        help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        fusion, size, precision, steps, warmup, allocator, loss, compiled = args.child
        height, width = parse_size(size)
        overrides = (f"tune_cpu_allocator={str(allocator == 'tuned').lower()}", f"model.compile={COMPILE[compiled]}")
        result = run_child(fusion, height, width, precision, int(steps), int(warmup), loss, overrides=overrides)
        print(json.dumps({**result, "compile": compiled}))
        return
    if args.steps < 1 or args.warmup < 1:
        parser.error("--steps and --warmup must be >= 1")

    from rich.console import Console
    from rich.progress import Progress
    from rich.table import Table

    console = Console()
    allocators = ALLOCATORS if args.allocator == "both" else (args.allocator,)
    losses = LOSSES if args.loss == "both" else (args.loss,)
    configs = [(f, s, p, a, lo, c) for s in args.sizes for f in args.fusions for p in args.precision
               for a in allocators for lo in losses for c in (args.compile if lo == "real" else ["off"])]
    load_before = os.getloadavg()
    results = []
    with Progress(console=console, transient=True) as progress:
        task = progress.add_task("training steps", total=len(configs))
        for fusion, size, precision, allocator, loss, compiled in configs:
            progress.update(task, description=f"{fusion} {size[0]}x{size[1]} {precision} ({allocator} allocator, "
                                              f"{loss} loss, compile {compiled})")
            results.append(run_configuration(fusion, size, precision, args.steps, args.warmup, args.timeout,
                                             allocator, loss, compiled))
            progress.advance(task)

    table = Table(title=f"training step, batch {BATCH} × 3 frames, CPU ({os.cpu_count()} cores), "
                        f"{args.steps} timed steps after {args.warmup} warm-up")
    left = ("fusion", "loss", "compile", "precision", "allocator")
    for column in ("fusion", "loss", "compile", "size", "precision", "allocator", "median s/step", "mean s/step",
                   "min s/step", "CPU s/step", "samples/s", "1st step s", "peak RSS (MiB)", "vs fp32 ref",
                   "vs same-precision ref", "target (mlf)"):
        table.add_column(column, justify="left" if column in left else "right", no_wrap=True)
    for r in results:
        refs = REFERENCE_S.get((r["height"], r["width"]), {})
        table.add_row(
            r["fusion"], r["loss"], r["compile"], f"{r['height']}x{r['width']}", r["precision"], r["allocator"],
            f"{r['seconds_per_step']:.2f}", f"{r['mean_seconds_per_step']:.2f}", f"{r['min_seconds_per_step']:.2f}",
            f"{r['cpu_seconds_per_step']:.2f}", f"{r['samples_per_s']:.2f}", f"{r['first_step_s']:.1f}",
            f"{r['peak_rss_mib']:.0f}", ratio_text(r["seconds_per_step"], refs.get("fp32")),
            ratio_text(r["seconds_per_step"], refs.get(r["precision"])), verdict(r),
        )
    if not console.is_terminal:
        console.width = max(console.width, 220)  # pipes and logs: never fold the figures
    console.print(table)
    load_after = os.getloadavg()
    console.print(f"1-min load average: {load_before[0]:.1f} before, {load_after[0]:.1f} after, on "
                  f"{os.cpu_count()} cores (a shared machine inflates s/step; CPU s/step much less)")
    console.print("reference: authors' nets, trivial loss: 192x640 fp32 7.7 s, bf16 autocast 4.8 s; 64x192 fp32 0.95 s")
    for line in ratio_lines(results):
        console.print(line)
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
