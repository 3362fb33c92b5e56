"""Training-data throughput: snippets/s through the training DataLoader, and the generator's frames/s.

    python benchmarks/data_throughput.py                      # generates small sets in a temp dir
    python benchmarks/data_throughput.py --root DIR --stored 192x640 --sizes 192x640
    python benchmarks/data_throughput.py --keep data/bench    # keep (and reuse) the generated sets

For each case the loader runs with ``--workers`` processes (default 2) and the figures are:
``loader``: snippets/s delivered by the DataLoader (decode, resize, flip, collate in workers);
``+finish``: the same including the batch finishing that Lightning runs in the main process
(``on_after_batch_transfer``: colour jitter and pyramid; on the GPU in a GPU run, on the CPU here);
``worker CPU ms/snippet``: CPU time a worker spends per snippet, which does not depend on how busy
the machine is (the measured rates do: the load average is printed with them).
The target is >= 60 snippets/s at 192x640.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import torch
from rich.console import Console
from rich.table import Table

from fusionvo.data import KittiOdometryDataModule
from fusionvo.data.synthetic import SyntheticConfig, ensure_synthetic_dataset

TARGET = 60.0  # snippets/s at 192x640
console = Console(width=150)


def parse_size(text: str) -> tuple[int, int]:
    try:
        height, width = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size {text!r}: expected HxW, e.g. 192x640") from None
    return height, width


def generate(out: Path, size: tuple[int, int], frames: int, sequences: int) -> tuple[Path, float | None]:
    """A small synthetic set at ``size``; returns (root, generator frames/s or None when reused)."""
    cfg = SyntheticConfig(height=size[0], width=size[1], num_train=sequences, num_val=0, num_test=0,
                          frames=(frames, frames), seed=0)
    root = out / f"synthetic_{size[0]}x{size[1]}"
    existed = (root / "fingerprint.txt").is_file()
    start = time.perf_counter()
    ensure_synthetic_dataset(cfg, root)
    elapsed = time.perf_counter() - start
    reused = existed and elapsed < 2.0
    return root, None if reused else sequences * frames / elapsed


def cpu_ms_per_snippet(dm: KittiOdometryDataModule, count: int = 24) -> float:
    """CPU time one snippet costs a worker (decode, resize, flip, to tensor), in ms; independent of the load."""
    dataset = dm.train_dataset()
    dataset[0]
    start = time.process_time()
    for i in range(count):
        dataset[(i * 7) % len(dataset)]
    return (time.process_time() - start) / count * 1e3


def throughput(root: Path, size: tuple[int, int], cache: bool, args: argparse.Namespace) -> tuple[float, float, float]:
    """(loader snippets/s, loader + finishing snippets/s over ``args.batches`` batches after warm-up,
    worker CPU ms per snippet)."""
    dm = KittiOdometryDataModule(root, height=size[0], width=size[1], batch_size=args.batch_size,
                                 num_workers=args.workers, train_sequences=None, val_sequences=[],
                                 test_sequences=[], cache_images=cache, seed=0, pin_memory=False)
    dm.setup("fit")
    cpu_ms = cpu_ms_per_snippet(dm)
    loader = dm.train_dataloader()

    def batches(loader):
        while True:  # several epochs when the set is small, as in training
            yield from loader

    stream = batches(loader)
    for _ in range(args.warmup):
        next(stream)
    start = time.perf_counter()
    collected = [next(stream) for _ in range(args.batches)]
    loader_time = time.perf_counter() - start
    start = time.perf_counter()
    for batch in collected:
        dm.on_after_batch_transfer(batch, 0)
    finish_time = time.perf_counter() - start
    snippets = args.batches * args.batch_size
    del stream, loader
    return snippets / loader_time, snippets / (loader_time + finish_time), cpu_ms


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", type=Path, help="an existing KITTI-layout dataset (skips generation)")
    parser.add_argument("--stored", type=parse_size, default=(192, 640), help="stored size of --root (HxW)")
    parser.add_argument("--sizes", type=parse_size, nargs="+", help="input sizes to load --root at")
    parser.add_argument("--keep", type=Path, help="generate into (and reuse) this folder instead of a temp dir")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--batches", type=int, default=30)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--frames", type=int, default=40, help="frames per generated sequence")
    parser.add_argument("--sequences", type=int, default=2, help="generated sequences per size")
    args = parser.parse_args()
    torch.set_num_threads(1)  # the main process only collects and finishes batches

    cases: list[tuple[Path, tuple[int, int], tuple[int, int], bool]] = []
    gen_rows = []
    with tempfile.TemporaryDirectory() as tmp:
        out = args.keep or Path(tmp)
        if args.root:
            for size in args.sizes or [args.stored]:
                cases += [(args.root, args.stored, size, False), (args.root, args.stored, size, True)]
        else:
            for stored, sizes in (((192, 640), [(192, 640)]), ((96, 320), [(96, 320), (64, 192)])):
                console.print(f"generating {args.sequences}x{args.frames} frames at {stored[0]}x{stored[1]} …")
                root, fps = generate(out, stored, args.frames, args.sequences)
                gen_rows.append((stored, fps))
                for size in sizes:
                    cases += [(root, stored, size, False), (root, stored, size, True)]

        table = Table(title=f"training DataLoader, {args.workers} workers, batch {args.batch_size}, "
                            f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
        columns = ("stored", "input", "cache", "loader snippets/s", "+finish snippets/s", "loader / target",
                   "worker CPU ms/snippet", "CPU-bound snippets/s")
        for column in columns:
            table.add_column(column, justify="right")
        for root, stored, size, cache in cases:
            loader_rate, finished_rate, cpu_ms = throughput(root, size, cache, args)
            ratio = f"{loader_rate / TARGET:.2f}x" if size == (192, 640) else "-"
            table.add_row(f"{stored[0]}x{stored[1]}", f"{size[0]}x{size[1]}", "yes" if cache else "no",
                          f"{loader_rate:.0f}", f"{finished_rate:.0f}", ratio, f"{cpu_ms:.1f}",
                          f"{args.workers * 1000 / cpu_ms:.0f}")
        console.print(table)
        for stored, fps in gen_rows:
            text = "reused (not timed)" if fps is None else f"{fps:.1f} frames/s"
            console.print(f"generator at {stored[0]}x{stored[1]} (default settings, workers=2): {text}")
        console.print(f"target: >= {TARGET:.0f} snippets/s at 192x640 (loader / target above); CPU-bound = "
                      f"{args.workers} workers / worker CPU time: an upper bound on {args.workers} free cores")


if __name__ == "__main__":
    main()
