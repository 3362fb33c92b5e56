"""Issue 5's GPU check, as one prepared script for a lent device machine (never needed by the tests).

    bash benchmarks/gpu_check.sh                  # on the device machine: carried wheels, then this into $OUT
    python benchmarks/gpu_check.py --out DIR      # anywhere with CUDA
    python benchmarks/gpu_check.py --out DIR --smoke   # the same code on CPU at toy sizes (plumbing only)

Three parts, each written to ``DIR/gpu_check.json`` and ``DIR/gpu_check.md`` as soon as it ends, so a run
cut short still leaves what it measured (the end-to-end run's data and checkpoints go to ``--work``;
its log and metrics.json are copied into DIR):

1. **Training step of the paper's setting**: 192×640, batch 12, ``mlf``, the real loss, Adam, in
   bf16-mixed and fp32 (``benchmarks/train_throughput.py``'s step, synchronised on CUDA), median s/step
   after 2 warm-up steps, samples/s and peak GPU memory; and bf16-mixed with ``model.compile=true``
   (``torch.compile`` of both nets and the loss), its first step's time (compiling included) beside it.
2. **Pose inference per pair**, batch 1, 192×640, fp32 and bf16 weights: the mlf pose net alone, and the
   whole pair (depth net on both frames + pose net). The paper reports 27 ms on a GTX 1080Ti.
3. **End to end**: ``fusionvo.train experiment=paper_kitti`` on a paper-sized (192×640) synthetic
   KITTI-format set, generated first (fewer and shorter sequences than the default set, so that it fits
   a device lease), for ``--train-steps`` steps, validation every ``--val-every``, then the test stage;
   its run directory's metrics.json gives the test t_rel against straight motion.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

PAPER_SIZE, PAPER_BATCH = (192, 640), 12
SMOKE_SIZE, SMOKE_BATCH = (64, 128), 2  # about the smallest the nets take (1/32 must be 2 pixels)
PAPER_POSE_MS = 27.0  # MLF-VO, GTX 1080Ti


def environment(cuda: bool) -> dict:
    import torch

    info = {"torch": torch.__version__, "python": platform.python_version(), "cuda_available": cuda,
            "cpu_count": os.cpu_count()}
    if cuda:
        props = torch.cuda.get_device_properties(0)
        info.update(device=torch.cuda.get_device_name(0), cuda=torch.version.cuda,
                    capability=f"{props.major}.{props.minor}", gpu_memory_gib=round(props.total_memory / 2**30, 1),
                    cudnn=torch.backends.cudnn.version())
    else:
        info["device"] = f"CPU ({platform.processor() or platform.machine()})"
    return info


def training_steps(smoke: bool, steps: int) -> list[dict]:
    """Part 1: one row per (precision, model.compile), each in a fresh subprocess (its own peak memory and
    cuDNN state). The smoke run leaves the compiled row out and warms up one step, not two: on 2 CPU cores
    without native bf16, inductor takes ~2 min for the loss alone and a bf16 step ~6 s, and
    tests/test_compile.py checks ``model.compile``'s step already; the row is the same call with one
    override more."""
    size, batch = (SMOKE_SIZE, SMOKE_BATCH) if smoke else (PAPER_SIZE, PAPER_BATCH)
    warmup = 1 if smoke else 2
    settings = [("bf16", "false"), ("fp32", "false")] + ([] if smoke else [("bf16", "true")])
    rows = []
    for precision, compile_value in settings:
        overrides = ("tune_cpu_allocator=false", f"model.compile={compile_value}")
        code = (
            "import json, train_throughput as t; "
            f"print(json.dumps(t.run_child('mlf', {size[0]}, {size[1]}, {precision!r}, {steps}, {warmup}, batch={batch}, "
            f"accelerator={'cpu' if smoke else 'gpu'!r}, overrides={overrides!r})))"
        )
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO / "benchmarks",
                              env={**os.environ, "PYTHONWARNINGS": "ignore"}, timeout=900)
        lines = [line for line in done.stdout.splitlines() if line.startswith("{")]
        if done.returncode != 0 or not lines:
            rows.append({"precision": precision, "compile": compile_value, "error": (done.stderr or done.stdout)[-1500:]})
        else:
            rows.append({**json.loads(lines[-1]), "compile": compile_value})
    return rows


def pose_inference(smoke: bool, iters: int) -> list[dict]:
    """Part 2: median ms per pair at batch 1, CUDA-synchronised, fp32 and bf16 weights."""
    import torch

    from fusionvo.models import DepthNet, build_pose_net, set_precision

    cuda = torch.cuda.is_available() and not smoke
    device = torch.device("cuda" if cuda else "cpu")
    height, width = SMOKE_SIZE if smoke else PAPER_SIZE
    torch.manual_seed(0)
    pose = build_pose_net("mlf", height=height, width=width).to(device).eval()
    depth = DepthNet().to(device).eval()
    rgb = torch.rand(2, 3, height, width, device=device)

    def median_ms(fn) -> float:
        for _ in range(max(3, iters // 5)):
            fn()
        times = []
        for _ in range(iters):
            if cuda:
                torch.cuda.synchronize()
            start = time.perf_counter()
            fn()
            if cuda:
                torch.cuda.synchronize()
            times.append(1000 * (time.perf_counter() - start))
        return statistics.median(times)

    rows = []
    with torch.inference_mode():
        for precision in ("fp32", "bf16"):
            set_precision(pose, precision)
            set_precision(depth, precision)
            disp = depth(rgb).disp[0]
            pose_only = median_ms(lambda d=disp: pose(rgb[:1], rgb[1:], d[:1], d[1:]))

            def pair() -> torch.Tensor:
                d = depth(rgb).disp[0]  # both frames of the pair in one call
                return pose(rgb[:1], rgb[1:], d[:1], d[1:])

            rows.append({"precision": precision, "pose_net_ms": pose_only, "pair_ms": median_ms(pair),
                         "height": height, "width": width, "iters": iters})
    return rows


def end_to_end(out: Path, work: Path, smoke: bool, train_steps: int, val_every: int) -> dict:
    """Part 3: data generation, then paper_kitti on it; wall times and the run's test metrics.

    Data and run directory go to ``work``; only the log and metrics.json are copied to ``out`` (a device
    machine returns a few small files from $OUT, and checkpoints are not among them).
    """
    data_root = work / "synthetic_paper"
    run_dir = work / "paper_kitti_run"
    size = SMOKE_SIZE if smoke else PAPER_SIZE
    generator = [f"height={size[0]}", f"width={size[1]}", "num_train=2", "num_val=1", "num_test=2",
                 "frames=[40,40]" if smoke else "frames=[260,260]", f"workers={min(5, os.cpu_count() or 1)}"]
    if smoke:
        generator += ["supersample=1", "hard_cases=false"]
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "fusionvo.data.synthetic", f"out={data_root}", "progress=false",
                    *generator], check=True, cwd=REPO)
    generated_s = time.perf_counter() - start
    overrides = [
        "experiment=paper_kitti", "data=synthetic", "data.synthetic=null", f"data.root={data_root}",
        "data.train_sequences=null", "data.val_sequences=null", "data.test_sequences=null",
        f"data.height={size[0]}", f"data.width={size[1]}", f"data.num_workers={0 if smoke else 6}",
        "trainer.max_epochs=-1", f"trainer.max_steps={train_steps}", "trainer.check_val_every_n_epoch=null",
        f"trainer.val_check_interval={val_every}", "model.scheduler_interval=step",
        f"model.scheduler.milestones=[{train_steps // 2}]", f"callbacks.last_checkpoint.every_n_train_steps={val_every}",
        "logger=csv", f"hydra.run.dir={run_dir}", "callbacks.progress_bar=null",
    ]
    if smoke:
        overrides += ["trainer=cpu", f"data.batch_size={SMOKE_BATCH}", "data.eval_batch_size=4"]
    shutil.rmtree(run_dir, ignore_errors=True)  # a rerun must not read the last run's metrics.json
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "fusionvo.train", *overrides], cwd=REPO, capture_output=True,
                          text=True, env={**os.environ, "WANDB_MODE": "disabled"})
    trained_s = time.perf_counter() - start
    (out / "paper_kitti_run.log").write_text(done.stdout[-200_000:] + "\n--- stderr ---\n" + done.stderr[-200_000:])
    result = {"command": "python -m fusionvo.train " + " ".join(overrides), "returncode": done.returncode,
              "generate_s": generated_s, "train_and_test_s": trained_s, "steps": train_steps}
    result["run_dir"] = str(run_dir)
    metrics_file = run_dir / "metrics.json"
    if metrics_file.is_file():
        shutil.copyfile(metrics_file, out / "paper_kitti_metrics.json")
        metrics = json.loads(metrics_file.read_text())
        keys = ("status", "error", "test", "baseline_straight", "best_val", "train_seconds", "test_depth")
        result["metrics"] = {key: metrics[key] for key in keys if key in metrics}
    else:
        result["error"] = done.stderr[-1500:]
    return result


def _fmt(value: object, digits: int = 2) -> str:
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def markdown(report: dict) -> str:
    env = report["environment"]
    lines = [f"# GPU check: {env.get('device')}", "",
             f"torch {env.get('torch')}, CUDA {env.get('cuda', '—')}, cuDNN {env.get('cudnn', '—')}, "
             f"{env.get('cpu_count')} CPU cores; {report['date']}; commit {report.get('commit', '?')}"
             + (" — **smoke run on CPU at toy sizes: the figures mean nothing**" if report["smoke"] else ""), ""]
    if "train_step" in report:
        lines += ["## Training step (mlf, real loss, Adam)", "",
                  "| precision | model.compile | size | batch | median s/step | first step s | samples/s | peak GPU MiB |",
                  "|---|---|---|---|---|---|---|---|"]
        for r in report["train_step"]:
            if "error" in r:
                lines.append(f"| {r['precision']} | {r.get('compile', 'false')} | failed: "
                             f"{r['error'].splitlines()[-1] if r['error'] else '?'} |")
                continue
            lines.append(f"| {r['precision']} | {r.get('compile', 'false')} | {r['height']}x{r['width']} | {r['batch']} "
                         f"| {_fmt(r['seconds_per_step'], 3)} | {_fmt(r.get('first_step_s', '—'), 1)} "
                         f"| {_fmt(r['samples_per_s'], 1)} | {_fmt(r.get('peak_gpu_mib', '—'), 0)} |")
        by = {(r["precision"], r.get("compile", "false") != "false"): r["seconds_per_step"]
              for r in report["train_step"] if "error" not in r}
        if {("bf16", False), ("fp32", False)} <= set(by):
            lines += ["", f"bf16-mixed / fp32 step: {by['bf16', False] / by['fp32', False]:.2f}"]
        if {("bf16", False), ("bf16", True)} <= set(by):
            lines += ["", f"compiled / eager bf16-mixed step: {by['bf16', True] / by['bf16', False]:.2f}"]
        lines.append("")
    if "pose_inference" in report:
        lines += ["## Pose inference per pair (batch 1)", "",
                  "| weights | pose net ms | depth (2 frames) + pose ms | vs paper's 27 ms (pose net) |", "|---|---|---|---|"]
        for r in report["pose_inference"]:
            lines.append(f"| {r['precision']} | {_fmt(r['pose_net_ms'])} | {_fmt(r['pair_ms'])} "
                         f"| {r['pose_net_ms'] / PAPER_POSE_MS:.2f} |")
        lines.append("")
    if "end_to_end" in report:
        e = report["end_to_end"]
        lines += ["## End to end: experiment=paper_kitti on the paper-sized synthetic set", "",
                  f"`{e['command']}`", "",
                  f"exit {e['returncode']}; data generation {e['generate_s']:.0f} s; {e['steps']} steps + validations + "
                  f"test {e['train_and_test_s']:.0f} s", ""]
        test = e.get("metrics", {}).get("test", {})
        straight = e.get("metrics", {}).get("baseline_straight", {})
        if test:
            avg, base = test.get("average", {}), straight.get("average", {})
            lines += ["| | t_rel (%) | r_rel (deg/100 m) | ATE RMSE (m) |", "|---|---|---|---|"]
            for name, row in (("mlf, test average", avg), ("straight motion", base)):
                lines.append(f"| {name} | {_fmt(row.get('t_rel'))} | {_fmt(row.get('r_rel'))} | {_fmt(row.get('ate_rmse'))} |")
            lines += ["", f"all test metrics: `{json.dumps(test)}`", ""]
        elif "error" in e:
            lines += ["```", e["error"], "```", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path(os.environ.get("OUT", REPO / "logs" / "gpu_check")))
    parser.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "fusionvo_gpu_check",
                        help="where the end-to-end data and run directory go (not --out: checkpoints are big)")
    parser.add_argument("--smoke", action="store_true", help="CPU, toy sizes: checks the script, not the GPU")
    parser.add_argument("--steps", type=int, default=8, help="timed training steps per precision")
    parser.add_argument("--iters", type=int, default=50, help="timed pose-inference calls per precision")
    parser.add_argument("--train-steps", type=int, default=300, help="end-to-end paper_kitti steps")
    parser.add_argument("--val-every", type=int, default=100)
    parser.add_argument("--parts", default="train_step,pose_inference,end_to_end")
    args = parser.parse_args(argv)
    import torch

    cuda = torch.cuda.is_available()
    if not cuda and not args.smoke:
        print("error: no CUDA device visible (torch.cuda.is_available() is False); use --smoke to check the "
              "script on CPU", file=sys.stderr)
        return 2
    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    known = ("train_step", "pose_inference", "end_to_end")
    if bad := [p for p in parts if p not in known]:
        parser.error(f"--parts: unknown {bad}; expected a comma list of {', '.join(known)}")
    args.out.mkdir(parents=True, exist_ok=True)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=REPO).stdout.strip()
    report = {"environment": environment(cuda and not args.smoke), "smoke": args.smoke,
              "date": time.strftime("%Y-%m-%d %H:%M"), "commit": commit or "?"}

    def save() -> None:
        (args.out / "gpu_check.json").write_text(json.dumps(report, indent=2) + "\n")
        (args.out / "gpu_check.md").write_text(markdown(report) + "\n")

    save()
    for part in parts:
        start = time.perf_counter()
        print(f"[gpu_check] {part} ...", flush=True)
        if part == "train_step":
            report[part] = training_steps(args.smoke, args.steps)
        elif part == "pose_inference":
            report[part] = pose_inference(args.smoke, args.iters)
        else:
            report[part] = end_to_end(args.out, args.work, args.smoke, args.train_steps, args.val_every)
        print(f"[gpu_check] {part} done in {time.perf_counter() - start:.0f} s", flush=True)
        save()
    print(markdown(report))
    failed = [r for r in report.get("train_step", []) if "error" in r]
    return 1 if failed or report.get("end_to_end", {}).get("returncode", 0) != 0 else 0


if __name__ == "__main__":
    sys.exit(main())
