"""Where an exported model's time goes in ONNX Runtime: per operator type and per network part.

Runs each ``.onnx`` (float or int8, yolopc's or anyone's) on a random image with ONNX Runtime's
profiler, as ``yolopc predict`` runs it (CPU, full graph optimisation, ``--threads``), and adds
up the kernel time of every node by its operator type as ORT runs it (after fusion: ``Conv``,
``QLinearConv``, ``QuickGelu`` (fused SiLU), ``ReorderInput`` ...) and by the network part its
name says (``backbone.stem``, ``backbone.stages.2``, ``neck.spp``, ``head``, ``decode``;
layout changes ORT inserts have no part).

    python benchmarks/profile_onnx.py best.onnx best.int8.onnx --imgsz 320

Prints a table per model and writes ``docs/results/profile_onnx.json``.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from helpers import RESULTS


def network_part(node_name: str) -> str:
    """``/model/backbone/stages.2/stages.2.1/Conv`` -> ``backbone.stages.2``; nodes outside
    the network (``/Gather_3``) -> ``decode``; nodes ORT added (``ReorderInput``) -> ``layout``."""
    if not node_name.startswith("/"):
        return "layout"
    words = node_name.strip("/").split("/")
    if words[0] != "model" or len(words) < 3:
        return "decode"
    if words[1] == "head":
        return "head"
    return f"{words[1]}.{words[2]}" if len(words) > 3 else words[1]


def profile(path: Path, imgsz: int, threads: int, runs: int) -> dict[str, Any]:
    """Kernel milliseconds per run of ``path``, by operator type and by network part."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.enable_profiling = True
    with tempfile.TemporaryDirectory() as tmp:
        options.profile_file_prefix = str(Path(tmp) / "profile")
        session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        name = session.get_inputs()[0].name
        image = np.random.default_rng(0).random((1, 3, imgsz, imgsz), np.float32)
        for _ in range(runs + 1):  # the first is a warm-up, left out below
            session.run(None, {name: image})
        events = json.loads(Path(session.end_profiling()).read_text())
    first = min((e for e in events if e.get("name") == "model_run"), key=lambda e: e["ts"])
    warm = first["ts"] + first["dur"]
    by_op: Counter[str] = Counter()
    by_part: Counter[str] = Counter()
    nodes: Counter[str] = Counter()
    for event in events:
        if (event.get("cat") != "Node" or not event["name"].endswith("_kernel_time")
                or event["ts"] < warm):
            continue
        op = event["args"]["op_name"]
        by_op[op] += event["dur"]
        nodes[op] += 1
        by_part[network_part(event["name"].removesuffix("_kernel_time"))] += event["dur"]
    scale = 1 / (1000 * runs)  # microseconds over all runs -> ms per run
    return {
        "model": str(path), "imgsz": imgsz, "threads": threads, "runs": runs,
        "total_ms": round(sum(by_op.values()) * scale, 3),
        "by_op": {op: {"ms": round(d * scale, 3), "nodes": nodes[op] // runs}
                  for op, d in by_op.most_common()},
        "by_part": {part: round(d * scale, 3) for part, d in by_part.most_common()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", type=Path, nargs="+", help=".onnx files")
    parser.add_argument("--imgsz", type=int, default=320)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--runs", type=int, default=30)
    parser.add_argument("--top", type=int, default=12, help="rows per table")
    parser.add_argument("--out", type=Path, default=RESULTS / "profile_onnx.json")
    args = parser.parse_args()

    results = []
    for path in args.models:
        if not path.is_file():
            raise SystemExit(f"{path}: no such model")
        found = profile(path, args.imgsz, args.threads, args.runs)
        results.append(found)
        print(f"\n{path} at {args.imgsz} px, {args.threads} threads: "
              f"{found['total_ms']:.1f} ms of kernels per run")
        print(f"  {'operator':24s} {'ms':>7s} {'nodes':>6s}    {'network part':24s} {'ms':>7s}")
        ops, parts = list(found["by_op"].items()), list(found["by_part"].items())
        for i in range(min(args.top, max(len(ops), len(parts)))):
            left = (f"{ops[i][0]:24s} {ops[i][1]['ms']:7.2f} {ops[i][1]['nodes']:6d}"
                    if i < len(ops) else " " * 39)
            right = f"{parts[i][0]:24s} {parts[i][1]:7.2f}" if i < len(parts) else ""
            print(f"  {left}    {right}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1) + "\n")
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
