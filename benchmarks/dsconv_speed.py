"""Dynamic snake convolution speed on the CPU: yolopc's row sampling beside ``grid_sample``.

    python benchmarks/dsconv_speed.py            # 2 threads, median of 20 after 3 warm-up runs
    python benchmarks/dsconv_speed.py --repeats 5

Times ``SnakeConv`` (morph "x" and "y") and ``DSConv`` with 9-point kernels, batch 1, at the
sizes ``yolo-pc-n`` meets on a 640x640 image (C=40 80x80, C=80 40x40) and a wider one (C=128
80x80): forward in eval mode under ``no_grad``, and forward + backward in train mode. The peer
is the ``grid_sample`` formulation of the original DSConv code (bilinear sampling of a
``(B, H, W*K, 2)`` grid, then a ``(1, K)`` convolution with stride K), run with the same
module's parameters; both paths are checked to agree before they are timed. Peer and module
runs alternate, so load from other processes slows both alike; the JSON keeps the fastest run
beside the median, and Linux's CPU pressure before and after. Prints a table and writes
``docs/results/dsconv.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from helpers import RESULTS as RESULTS_DIR
from yolopc.models.dsconv import DSConv, SnakeConv, accumulate_offsets

RESULTS = RESULTS_DIR / "dsconv.json"
SIZES = ((40, 80), (80, 40), (128, 80))  # (channels, side)
KERNEL = 9


def grid_sample_snake(snake: SnakeConv, x: torch.Tensor) -> torch.Tensor:
    """``snake(x)`` through ``grid_sample``: ``(B, c1, H, W) -> (B, c2, H, W)``."""
    offsets = torch.tanh(snake.offset(x))
    b, _, h, w = x.shape
    k = offsets.shape[1] // 2
    steps = offsets[:, :k] if snake.morph == "x" else offsets[:, k:]
    along = (torch.arange(k, dtype=x.dtype, device=x.device) - k // 2).view(1, k, 1, 1)
    rows = torch.arange(h, dtype=x.dtype, device=x.device).view(1, 1, h, 1)
    cols = torch.arange(w, dtype=x.dtype, device=x.device).view(1, 1, 1, w)
    across = snake.extend_scope * accumulate_offsets(steps)
    if snake.morph == "x":
        px, py = (cols + along).expand_as(steps), rows + across
    else:
        px, py = cols + across, (rows + along).expand_as(steps)
    grid = torch.stack(((2 * px + 1) / w - 1, (2 * py + 1) / h - 1), dim=-1)  # (B, K, H, W, 2)
    if snake.morph == "x":
        grid = grid.permute(0, 2, 3, 1, 4).reshape(b, h, w * k, 2)
    else:
        grid = grid.permute(0, 2, 1, 3, 4).reshape(b, h * k, w, 2)
    sampled = F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return snake.conv(sampled)  # (1, K) or (K, 1) conv with stride K


def grid_sample_dsconv(m: DSConv, x: torch.Tensor) -> torch.Tensor:
    """``m(x)`` with both snakes through ``grid_sample``."""
    branches = (m.conv(x), grid_sample_snake(m.snake_x, x), grid_sample_snake(m.snake_y, x))
    return m.merge(torch.cat(branches, dim=1))


def alternate(peer: Callable[[], None], ours: Callable[[], None], repeats: int,
              warmup: int) -> dict[str, float]:
    """Median and fastest milliseconds of ``peer`` and ``ours``, run in turn (same load)."""
    for _ in range(warmup):
        peer()
        ours()
    times: dict[str, list[float]] = {"peer": [], "ours": []}
    for i in range(repeats):
        order = (("peer", peer), ("ours", ours)) if i % 2 == 0 else (("ours", ours), ("peer", peer))
        for name, fn in order:
            start = time.perf_counter()
            fn()
            times[name].append(1e3 * (time.perf_counter() - start))
    return {
        "grid_sample_ms": statistics.median(times["peer"]),
        "yolopc_ms": statistics.median(times["ours"]),
        "grid_sample_min_ms": min(times["peer"]),
        "yolopc_min_ms": min(times["ours"]),
    }


def cases(channels: int) -> list[tuple[str, nn.Module, Callable[[torch.Tensor], torch.Tensor]]]:
    """(name, module, grid_sample peer) for the snakes and the whole DSConv."""
    snake_x = SnakeConv(channels, channels, KERNEL, "x")
    snake_y = SnakeConv(channels, channels, KERNEL, "y")
    dsconv = DSConv(channels, channels, kernel_size=KERNEL)
    return [
        ("SnakeConv x", snake_x, partial(grid_sample_snake, snake_x)),
        ("SnakeConv y", snake_y, partial(grid_sample_snake, snake_y)),
        ("DSConv", dsconv, partial(grid_sample_dsconv, dsconv)),
    ]


def measure(module: nn.Module, peer: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor,
            repeats: int, warmup: int) -> dict[str, dict[str, float]]:
    """Eval (``no_grad``) and train (forward + backward into input and weights) timings."""
    module.eval()
    with torch.no_grad():
        max_diff = (module(x) - peer(x)).abs().max().item()
        if max_diff > 1e-4:
            raise AssertionError(f"module and grid_sample peer differ by {max_diff}")
        results = {"eval": alternate(partial(peer, x), partial(module, x), repeats, warmup)}

    module.train()
    xt = x.clone().requires_grad_()
    grad = torch.randn_like(x)

    def step(fn: Callable[[torch.Tensor], torch.Tensor]) -> None:
        module.zero_grad(set_to_none=True)
        xt.grad = None
        fn(xt).backward(grad)

    results["train"] = alternate(partial(step, peer), partial(step, module), repeats, warmup)
    for timing in results.values():
        timing["eval_max_abs_diff"] = max_diff
    return results


def cpu_pressure() -> str | None:
    """Linux's share of recent time that runnable tasks waited for a CPU (other load)."""
    path = Path("/proc/pressure/cpu")
    return path.read_text().splitlines()[0] if path.exists() else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    pressure_before = cpu_pressure()
    rows = []
    for channels, side in SIZES:
        x = torch.randn(1, channels, side, side)
        for name, module, peer in cases(channels):
            for mode, timing in measure(module, peer, x, args.repeats, args.warmup).items():
                speedup = timing["grid_sample_ms"] / timing["yolopc_ms"]
                rows.append({"module": name, "channels": channels, "height": side, "width": side,
                             "mode": mode, **{k: round(v, 3) for k, v in timing.items()},
                             "speedup": round(speedup, 2)})

    print(f"{'module':<12} {'C':>4} {'HxW':>7} {'mode':<6} {'grid_sample':>11} {'yolopc':>9} "
          f"{'speed-up':>8}   (median of {args.repeats}, {args.threads} threads)")
    for r in rows:
        print(f"{r['module']:<12} {r['channels']:>4} {r['height']:>3}x{r['width']:<3} "
              f"{r['mode']:<6} {r['grid_sample_ms']:>8.2f} ms {r['yolopc_ms']:>6.2f} ms "
              f"{r['speedup']:>7.2f}x")
    report = {
        "benchmark": "dsconv",
        "peer": "grid_sample snake sampling + (1, K) stride-K conv (the original DSConv code)",
        "statistic": "median (and min) milliseconds, peer and yolopc alternating",
        "torch": torch.__version__, "threads": args.threads, "batch": 1, "kernel_size": KERNEL,
        "repeats": args.repeats, "warmup": args.warmup, "machine": platform.machine(),
        "processor": platform.processor(), "python": platform.python_version(),
        "cpu_pressure_before": pressure_before, "cpu_pressure_after": cpu_pressure(),
        "rows": rows,
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
