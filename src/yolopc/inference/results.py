"""What the predictor returns per image: :class:`Results`, with JSON, drawing and Labelme export.

The JSON of one image follows docs/design.md section 7 and the JSON Schema shipped beside this file
(``results.schema.json``)::

    {"image": "a.jpg", "width": 640, "height": 480, "frame": null,
     "shoots": [{"grade": "Bud2", "class_id": 1, "confidence": 0.91,
                 "box": [x1, y1, x2, y2],
                 "keypoints": {"bud_top": [x, y, conf], ...},      # only the class's own
                 "pose": {"overall_angle_deg": ..., "leaf1_spread_deg": ..., ...},
                 "picking_point": [x, y] | null,
                 "picking_point_3d_mm": [X, Y, Z] | null,
                 "pose_3d": {...} | null,
                 "track_id": 12 | null}]}                               # yolopc track only

Pixels are those of the original image (x right, y down). This module needs no torch.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from yolopc import schema
from yolopc.data.imageio import write_image
from yolopc.detections import Detections
from yolopc.pose.depth import shoot_3d
from yolopc.pose.geometry import shoot_pose
from yolopc.viz.draw import draw_predictions

SCHEMA_PATH = Path(__file__).with_name("results.schema.json")
LABELME_VERSION = "5.2.1"


def load_json_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of one image's prediction record."""
    return json.loads(SCHEMA_PATH.read_text())


def _round(values: Any, digits: int = 2) -> Any:
    return [round(float(v), digits) for v in values]


@dataclass
class Results:
    """The shoots found in one image (or one video frame).

    image: the source's name (file path, or ``array`` / a caller's name);
    width, height: the original image's size, pixels; frame: video frame index or ``None``;
    shoots: :class:`~yolopc.detections.Detections` in original pixels;
    kpt_conf: keypoints below this confidence are reported but count as missing for the pose;
    depth / camera: optional (H, W) depth map in mm and pinhole intrinsics for 3D;
    original: the (H, W, 3) uint8 BGR image, kept for :meth:`plot` (may be ``None``);
    track_ids: (M,) int track ids when the frame went through a tracker (``yolopc track``;
    -1: no confirmed track yet), else ``None``.
    """

    image: str
    width: int
    height: int
    shoots: Detections
    kpt_conf: float = 0.5
    frame: int | None = None
    depth: np.ndarray | None = field(default=None, repr=False)
    camera: dict[str, float] | None = None
    original: np.ndarray | None = field(default=None, repr=False)
    track_ids: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.shoots)

    @property
    def boxes(self) -> np.ndarray:
        """(M, 4) xyxy pixels."""
        return self.shoots.boxes

    @property
    def classes(self) -> np.ndarray:
        """(M,) class ids (0 Bud1, 1 Bud2)."""
        return self.shoots.classes

    @property
    def scores(self) -> np.ndarray:
        """(M,) confidences 0-1."""
        return self.shoots.scores

    @property
    def keypoints(self) -> np.ndarray:
        """(M, 6, 3) x, y pixels and confidence; slots the class does not own are zero."""
        return self.shoots.keypoints

    def poses(self) -> list[dict[str, Any]]:
        """The 2D pose of every shoot (:func:`yolopc.pose.geometry.shoot_pose`)."""
        return [shoot_pose(int(c), k, self.kpt_conf) for c, k in zip(self.classes, self.keypoints)]

    def shoot_records(self) -> list[dict[str, Any]]:
        """One JSON-ready dict per shoot (see the module docstring)."""
        records = []
        for row, (class_id, score, box, keypoints, pose) in enumerate(zip(
            self.classes, self.scores, self.boxes, self.keypoints, self.poses()
        )):
            class_id = int(class_id)
            owned = schema.CLASS_KEYPOINT_MASK[class_id]
            named = {name: [round(float(keypoints[i, 0]), 2), round(float(keypoints[i, 1]), 2),
                            round(float(keypoints[i, 2]), 4)]
                     for i, name in enumerate(schema.KEYPOINT_NAMES) if owned[i]}
            picking = schema.KEYPOINT_INDEX["picking_point"]
            usable = "picking_point" not in pose["missing_keypoints"]
            record = {
                "grade": schema.CLASS_NAMES[class_id],
                "class_id": class_id,
                "confidence": round(float(score), 4),
                "box": _round(box),
                "keypoints": named,
                "pose": pose,
                "picking_point": _round(keypoints[picking, :2]) if usable else None,
                "picking_point_3d_mm": None,
                "pose_3d": None,
            }
            if self.track_ids is not None:
                track_id = int(self.track_ids[row])
                record["track_id"] = track_id if track_id > 0 else None
            if self.depth is not None and self.camera is not None:
                pose_3d = shoot_3d(class_id, keypoints, self.depth, self.camera, self.kpt_conf)
                record["picking_point_3d_mm"] = pose_3d["picking_point_3d_mm"]
                record["pose_3d"] = pose_3d
            records.append(record)
        return records

    def to_dict(self) -> dict[str, Any]:
        """The JSON record of this image (validates against ``results.schema.json``)."""
        return {"image": self.image, "width": int(self.width), "height": int(self.height),
                "frame": self.frame, "shoots": self.shoot_records()}

    def to_json(self, indent: int | None = None) -> str:
        return json.dumps(self.to_dict(), indent=indent)

    def plot(self, image: np.ndarray | None = None, line_width: int | None = None) -> np.ndarray:
        """The image with every shoot drawn (boxes, keypoints, pose lines, angles): (H, W, 3)
        uint8 BGR. Uses the image the predictor read unless ``image`` is given."""
        canvas = self.original if image is None else image
        if canvas is None:
            raise ValueError(f"{self.image}: no image kept to draw on; pass image=...")
        angles = [pose["overall_angle_deg"] for pose in self.poses()]
        return draw_predictions(canvas, self.shoots, self.kpt_conf, angles, line_width,
                                self.track_ids)

    def save(self, path: str | Path) -> Path:
        """Write the annotated image to ``path`` (format from the suffix)."""
        write_image(Path(path), self.plot())
        return Path(path)

    def to_labelme(self, image_path: str) -> dict[str, Any]:
        """A Labelme 5 document of the predictions: per shoot a rectangle (``Bud1``/``Bud2``)
        and its usable keypoints as points, linked by ``group_id``, so that ``yolopc convert``
        reads it back. Confidences go into each shape's description."""
        shapes = []
        for group_id, (class_id, score, box, keypoints) in enumerate(
            zip(self.classes, self.scores, self.boxes, self.keypoints), start=1
        ):
            class_id = int(class_id)
            x1, y1, x2, y2 = (float(v) for v in box)
            shapes.append(_labelme_shape(schema.CLASS_NAMES[class_id], [[x1, y1], [x2, y2]],
                                         group_id, "rectangle", f"confidence={score:.3f}"))
            for slot, owned in enumerate(schema.CLASS_KEYPOINT_MASK[class_id]):
                x, y, conf = (float(v) for v in keypoints[slot])
                if owned and conf >= self.kpt_conf and np.isfinite([x, y]).all():
                    shapes.append(_labelme_shape(schema.LABELME_KEYPOINT_LABELS[slot], [[x, y]],
                                                 group_id, "point", f"confidence={conf:.3f}"))
        return {"version": LABELME_VERSION, "flags": {}, "shapes": shapes,
                "imagePath": image_path, "imageData": None,
                "imageHeight": int(self.height), "imageWidth": int(self.width)}


def _labelme_shape(label: str, points: list[list[float]], group_id: int, shape_type: str,
                   description: str) -> dict[str, Any]:
    return {"label": label, "points": [_round(p) for p in points], "group_id": group_id,
            "description": description, "shape_type": shape_type, "flags": {}, "mask": None}
