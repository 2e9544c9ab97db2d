"""Model summaries: parameters, GFLOPs (as the YOLO family reports them), per-group table,
output shapes per level.

GFLOPs are ``2 x multiply-accumulates`` of one image, counted by ``torch.utils.flop_counter``
(convolutions and matrix products; element-wise ops, pooling and sampling are not counted).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from yolopc.models.yolo_pose import YOLOPose


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def layer_groups(model: YOLOPose) -> list[tuple[str, str]]:
    """(display name, module path) of the groups in the table: stem, each stage, neck, head."""
    groups = [("stem", "backbone.stem")]
    groups += [(f"stage {i + 1} (stride {2 ** (i + 2)})", f"backbone.stages.{i}")
               for i in range(len(model.backbone.stages))]
    groups += [("neck: SPPCSPC", "neck.spp"), ("neck: PAN", "neck")]
    if model.detail is not None:
        groups.append(("keypoint detail", "detail"))
    groups.append(("head", "head"))
    if model.refiner is not None:
        groups.append(("keypoint refiner", "refiner"))
    return groups


def model_info(model: YOLOPose, imgsz: int | tuple[int, int] = 640) -> dict[str, Any]:
    """Parameters, GFLOPs at ``imgsz``, a per-group table and the output shape of each level."""
    height, width = (imgsz, imgsz) if isinstance(imgsz, int) else imgsz
    was_training = model.training
    model.eval()
    device = next(model.parameters()).device
    with FlopCounterMode(display=False) as counter, torch.no_grad():
        outputs = model(torch.zeros(1, 3, height, width, device=device))
    model.train(was_training)
    flops = counter.get_flop_counts()
    root = type(model).__name__

    def group_flops(path: str) -> int:
        return sum(flops.get(f"{root}.{path}", {}).values())

    modules = dict(model.named_modules())
    rows = []
    for name, path in layer_groups(model):
        params = count_parameters(modules[path])
        gflops = group_flops(path) / 1e9
        if path == "neck":
            params -= count_parameters(model.neck.spp)
            gflops -= group_flops("neck.spp") / 1e9
        rows.append({"group": name, "params": params, "gflops": round(gflops, 3)})
    return {
        "model": model.config.name,
        "imgsz": [height, width],
        "params": count_parameters(model),
        "gflops": round(counter.get_total_flops() / 1e9, 3),
        "groups": rows,
        "outputs": [{"stride": int(s), "shape": list(o.shape)}
                    for s, o in zip(model.strides.tolist(), outputs)],
        "config": model.config.to_dict(),
    }


def format_info(info: dict[str, Any]) -> str:
    """The summary as plain-text tables."""
    h, w = info["imgsz"]
    lines = [f"{info['model']}: {info['params'] / 1e6:.2f} M parameters, "
             f"{info['gflops']:.1f} GFLOPs at {w}x{h}", "",
             f"{'group':<22} {'params':>12} {'GFLOPs':>9}"]
    for row in info["groups"]:
        lines.append(f"{row['group']:<22} {row['params']:>12,} {row['gflops']:>9.2f}")
    lines += ["", f"{'stride':>6}  output shape (B, anchors, H, W, 5 + classes + 3 x keypoints)"]
    for out in info["outputs"]:
        lines.append(f"{out['stride']:>6}  {tuple(out['shape'])}")
    return "\n".join(lines)
