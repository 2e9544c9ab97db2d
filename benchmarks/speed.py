"""Batch-1 CPU latency and peak memory of yolopc presets beside Ultralytics pose models.

Every model runs in the same process with the same ``torch.set_num_threads``, after a
warm-up, and the median of ``--runs`` forward passes is reported. Ultralytics models are
built from their YAML (no weights are needed for timing) with 2 classes and 6 keypoints, as
ours; it comes with the ``peers`` extra and runs offline. Peak memory is measured in a fresh
subprocess per model: the maximum resident set size after one forward pass.

    python benchmarks/speed.py                        # the full table (several minutes)
    python benchmarks/speed.py --quick                # nano models at 320 only
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

from helpers import RESULTS, our_model
from helpers.peers import PEERS, own_peak_rss_mib, peer_model

OURS = ("yolo-pc-n", "yolo-pc-s", "yolo-pc")
MODES = ("fp32", "fused", "fused+channels_last", "bf16")


def build(name: str) -> torch.nn.Module:
    """A yolopc preset (``PRESET+KEY=VALUE`` changes its ModelConfig), or an Ultralytics pose
    model from its YAML (2 classes, 6 keypoints)."""
    if name in PEERS:
        return peer_model(name)
    return our_model(name).eval()


def prepare(model: torch.nn.Module, mode: str) -> tuple[torch.nn.Module, Callable]:
    """The model for a mode, and how to turn an input image batch into its input."""
    if mode in ("fused", "fused+channels_last"):
        model = model.fuse() if hasattr(model, "fuse") else model
    if mode == "fused+channels_last":
        model = model.to(memory_format=torch.channels_last)
        return model, lambda x: x.contiguous(memory_format=torch.channels_last)
    return model, lambda x: x


def time_forward(model: torch.nn.Module, x: torch.Tensor, mode: str, runs: int,
                 warmup: int) -> float:
    """Median milliseconds of one forward pass."""
    times = []
    with torch.no_grad(), torch.autocast("cpu", torch.bfloat16, enabled=mode == "bf16"):
        for i in range(warmup + runs):
            start = time.perf_counter()
            model(x)
            if i >= warmup:
                times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times)


def peak_memory_mb(name: str, size: int) -> float:
    """Peak RSS (MiB) of a fresh process that builds ``name`` and runs one forward pass."""
    result = subprocess.run(
        [sys.executable, __file__, "--memory-child", name, str(size)],
        capture_output=True, text=True, check=True, env=os.environ.copy())
    return float(result.stdout.strip().splitlines()[-1])


def memory_child(name: str, size: int) -> None:
    model = build(name)
    with torch.no_grad():
        model(torch.zeros(1, 3, size, size))
    print(own_peak_rss_mib())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", nargs="+", default=list(OURS))
    parser.add_argument("--peers", nargs="*", default=list(PEERS))
    parser.add_argument("--sizes", nargs="+", type=int, default=[640, 320])
    parser.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="nano models at 320 only")
    parser.add_argument("--no-memory", action="store_true")
    parser.add_argument("--out", type=Path, default=RESULTS / "speed.json")
    parser.add_argument("--memory-child", nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.memory_child:
        memory_child(args.memory_child[0], int(args.memory_child[1]))
        return
    if args.quick:
        args.models, args.peers, args.sizes = ["yolo-pc-n"], ["yolov8n-pose", "yolo26n-pose"], [320]

    rows = []
    print(f"batch 1, CPU, {args.threads} threads, median of {args.runs} runs after "
          f"{args.warmup} warm-up; torch {torch.__version__}")
    print(f"{'model':<16} {'size':>5} {'mode':<20} {'ms':>9} {'peak MiB':>9}")
    for name in args.models + args.peers:
        for size in args.sizes:
            memory = None if args.no_memory else peak_memory_mb(name, size)
            for mode in args.modes:
                model, to_input = prepare(build(name), mode)
                ms = time_forward(model, to_input(torch.zeros(1, 3, size, size)), mode,
                                  args.runs, args.warmup)
                rows.append({"model": name, "peer": name in PEERS, "size": size, "mode": mode,
                             "latency_ms": round(ms, 2), "peak_rss_mib": memory})
                shown = "" if memory is None else f"{memory:.0f}"
                print(f"{name:<16} {size:>5} {mode:<20} {ms:>9.1f} {shown:>9}", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "threads": args.threads, "runs": args.runs, "torch": torch.__version__,
        "machine": platform.processor() or platform.machine(), "rows": rows}, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
