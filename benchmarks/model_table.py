"""Parameters and GFLOPs of every preset at 640 x 640, beside the paper's Table 3.

GFLOPs are 2 x multiply-accumulates of one image counted by ``torch.utils.flop_counter``
(``yolopc.models.summary``). Prints a Markdown table and writes JSON.

    python benchmarks/model_table.py [--imgsz 640]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from helpers import RESULTS
from yolopc.models.summary import model_info
from yolopc.models.yolo_pose import YOLOPose, preset, preset_names

TABLE_3 = {
    "yolov7-w6-pose": (79.93, 101.0),
    "ghost": (49.29, 60.1),
    "ghost-ela": (50.34, 60.5),
    "ghost-ela-dsconv": (64.94, 115.2),
    "yolo-pc": (64.94, 115.2),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--imgsz", type=int, default=640)
    parser.add_argument("--out", type=Path, default=RESULTS / "model_table.json")
    args = parser.parse_args()
    rows = []
    print("| preset | params (M) | GFLOPs | paper params (M) | paper GFLOPs |")
    print("|---|---|---|---|---|")
    for name in preset_names():
        info = model_info(YOLOPose(preset(name)), args.imgsz)
        paper = TABLE_3.get(name)
        rows.append({"preset": name, "params": info["params"], "gflops": info["gflops"],
                     "paper_params_m": paper[0] if paper else None,
                     "paper_gflops": paper[1] if paper else None})
        paper_text = f"{paper[0]:.2f} | {paper[1]:.1f}" if paper else "- | -"
        print(f"| `{name}` | {info['params'] / 1e6:.2f} | {info['gflops']:.1f} | {paper_text} |",
              flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"imgsz": args.imgsz, "rows": rows}, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
