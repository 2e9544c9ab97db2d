"""``yolopc convert``: a folder of Labelme files -> the dataset layout of docs/design.md section 6.

The conversion reads every file first, splits by source photo, and only then writes, so that
``strict=True`` can refuse a dataset with problems without writing anything. A depth map beside
an image (``{image stem}_depth.png``, or ``_depth.npy``; beside the JSON file for an embedded
image) is copied unchanged to ``depth/{split}/{output stem}_depth.png`` (or ``.npy``), and
``camera.json`` of the source folder to the dataset's root.
"""

from __future__ import annotations

import base64
import hashlib
import json
import shutil
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path, PureWindowsPath
from typing import Any

from yolopc import __version__, schema
from yolopc.data import formats
from yolopc.data.imageio import mean_grey
from yolopc.data.labelme import (
    MISSING_IMAGE,
    NOT_LABELME,
    UNREADABLE_JSON,
    LabelmeFile,
    read_labelme,
)
from yolopc.data.labelme_shapes import (
    POINTS_WITHOUT_BOX,
    UNKNOWN_LABEL,
    GroupingOptions,
    Problem,
)
from yolopc.data.labels import LabelResolver
from yolopc.data.split import group_items, pattern_key, split_groups
from yolopc.progress import progress_bar

CAMERA_FILE = "camera.json"
DEPTH_SUFFIXES = ("_depth.png", "_depth.npy")
"""How a depth map beside an image is named: the image's stem and one of these."""
NO_USABLE_SHOOT = "no_usable_shoot"
RENAMED_OUTPUT = "renamed_output"


@dataclass
class ConvertOptions:
    """Options of ``yolopc convert`` (see its ``--help``)."""

    test_count: int | None = None
    test_ratio: float | None = None
    val_ratio: float = 0.1
    seed: int = 0
    label_map: dict[str, str] = field(default_factory=dict)
    strict: bool = False
    box_from: str | None = GroupingOptions.box_from
    box_margin: float = GroupingOptions.box_margin
    default_class: str = GroupingOptions.default_class
    """``box_from``, ``box_margin``, ``default_class``: :class:`GroupingOptions`."""
    group_pattern: str | None = None
    eval_oks_sigmas: tuple[float, ...] = schema.DEFAULT_EVAL_OKS_SIGMAS
    overwrite: bool = False

    @property
    def grouping(self) -> GroupingOptions:
        return GroupingOptions(self.box_from, self.box_margin, self.default_class)


@dataclass
class ConvertReport:
    """What a conversion found and did."""

    files: int
    images: dict[str, int]
    shoots: dict[str, int]
    problems: list[Problem]
    written: bool
    destination: Path
    empty_reason: str | None = None
    """Why no shoot was kept (and nothing written), with the option that would help."""

    @property
    def skipped_shapes(self) -> int:
        return sum(p.action == "skipped" for p in self.problems)


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def find_labelme_files(src: Path, exclude: Path | None = None) -> list[Path]:
    """Every ``*.json`` under ``src`` (recursive, sorted), except camera files and ``exclude``."""
    files = []
    for path in sorted(Path(src).rglob("*.json")):
        if path.name == CAMERA_FILE:
            continue
        try:
            inside_exclude = exclude is not None and path.resolve().is_relative_to(exclude)
        except (OSError, RuntimeError):  # a symlink loop: reported when it is read
            inside_exclude = False
        if not inside_exclude:
            files.append(path)
    return files


def _relative(path: Path, root: Path) -> str:
    return path.relative_to(root).as_posix() if path.is_relative_to(root) else str(path)


def flat_stem(name: str) -> str:
    """``day1/IMG_1.json`` -> ``day1__IMG_1``."""
    return Path(name).with_suffix("").as_posix().replace("/", "__")


def output_stems(names: list[str]) -> list[str]:
    """Flat, unique output stems of source JSON names (relative paths), in the same order.

    ``day1/IMG_1.json`` -> ``day1__IMG_1`` (:func:`flat_stem`). When sources flatten to one
    stem (``a/x.json`` and ``a__x.json``), or to stems that differ only in case (one file on
    Windows and macOS), the first in name order keeps it and the others get ``~2``, ``~3``...
    """
    flat = [flat_stem(name) for name in names]
    taken = {stem.casefold() for stem in flat}
    seen: set[str] = set()
    stems = [""] * len(names)
    for i in sorted(range(len(names)), key=lambda i: names[i]):
        stem = flat[i]
        if stem.casefold() in seen:
            n = 2
            while f"{stem}~{n}".casefold() in taken:
                n += 1
            stem = f"{stem}~{n}"
            taken.add(stem.casefold())
        seen.add(stem.casefold())
        stems[i] = stem
    return stems


def _source_photo_key(parsed: LabelmeFile) -> str:
    """The photo a file was labelled on: its resolved ``imagePath`` (a crop names its photo)."""
    declared = parsed.declared_image
    if not declared:
        return "photo:" + str(parsed.json_path.with_suffix("").resolve())
    windows = PureWindowsPath(declared)
    if windows.drive or declared.startswith(("/", "\\")):
        return "photo-name:" + windows.stem.lower()
    posix = windows.as_posix() if "\\" in declared else declared
    return "photo:" + str((parsed.json_path.parent / posix).with_suffix("").resolve())


def _image_bytes(parsed: LabelmeFile) -> bytes:
    """The encoded bytes of the image the file uses (the file, or the decoded imageData)."""
    if parsed.image_from == "file":
        return parsed.image_path.read_bytes()
    record = json.loads(parsed.json_path.read_text(encoding="utf-8"))
    return base64.b64decode(record["imageData"])


def _source_depth(parsed: LabelmeFile) -> Path | None:
    """The depth map beside the file's image (beside the JSON for an embedded image), if any."""
    base = parsed.image_path if parsed.image_from == "file" else parsed.json_path
    for suffix in DEPTH_SUFFIXES:
        candidate = base.with_name(base.stem + suffix)
        if candidate.is_file():
            return candidate
    return None


def _copy_depth(source: Path, dst: Path, split: str, stem: str) -> tuple[str, bytes]:
    """Copy a depth map byte for byte to ``depth/{split}/{stem}_depth.*``; (its path, bytes)."""
    rel = f"depth/{split}/{stem}_depth{source.suffix.lower()}"
    data = source.read_bytes()
    (dst / rel).parent.mkdir(parents=True, exist_ok=True)
    (dst / rel).write_bytes(data)
    return rel, data


def _summary_table(problems: list[Problem]) -> list[dict[str, Any]]:
    counts = Counter((p.kind, p.action) for p in problems)
    examples: dict[tuple[str, str], Problem] = {}
    for p in problems:
        examples.setdefault((p.kind, p.action), p)
    return [
        {"kind": kind, "action": action, "count": count,
         "example": f"{examples[(kind, action)].file}: {examples[(kind, action)].shape}: "
                    f"{examples[(kind, action)].problem}"}
        for (kind, action), count in sorted(counts.items())
    ]


def why_empty(files: int, problems: list[Problem], src: Path) -> str:
    """Why a conversion kept no shoot, from the problems it met, and what would help."""
    if files == 0:
        return f"{src} holds no Labelme JSON file."
    kinds = Counter(p.kind for p in problems if p.action == "skipped")
    if kinds[POINTS_WITHOUT_BOX]:
        return ("The files have keypoints but no Bud1/Bud2 rectangles: add --box-from "
                "keypoints to make each shoot's box from its points.")
    if kinds[UNKNOWN_LABEL]:
        labels = sorted({p.problem for p in problems if p.kind == UNKNOWN_LABEL})[:3]
        return ("Labels were not recognised (" + "; ".join(labels) + "): name them as the "
                "paper does or map them with --map FROM=TO.")
    if kinds[MISSING_IMAGE] or kinds[UNREADABLE_JSON] or kinds[NOT_LABELME]:
        return ("No file could be used with its image (missing images, unreadable or "
                "non-Labelme JSON): see the problems above.")
    if not kinds:
        return "The files hold no Bud1 or Bud2 rectangle."
    common = ", ".join(f"{kind} ({count})" for kind, count in kinds.most_common(3))
    return f"Every shoot was skipped, most often for: {common}; see the problems above."


def format_report(report: ConvertReport, details: int = 20) -> str:
    """The terminal summary: counts per split and class, then the problem table."""
    lines = [
        f"{report.files} Labelme files -> " + ", ".join(
            f"{split} {report.images.get(split, 0)}" for split in formats.SPLITS
        ) + " images; shoots: " + ", ".join(f"{k} {v}" for k, v in report.shoots.items()),
    ]
    if not report.problems:
        lines.append("no problems found")
    else:
        lines.append(f"{len(report.problems)} problems ({report.skipped_shapes} shapes or files "
                     "skipped):")
        table = _summary_table(report.problems)
        width = max(len(row["kind"]) for row in table)
        lines.append(f"  {'problem':<{width}}  {'action':<7}  {'count':>5}")
        for row in table:
            lines.append(f"  {row['kind']:<{width}}  {row['action']:<7}  {row['count']:>5}")
        for p in report.problems[:details]:
            lines.append(f"  {p.file}: {p.shape}: {p.problem}")
        if len(report.problems) > details:
            lines.append(f"  ... {len(report.problems) - details} more")
    if report.written:
        lines.append(f"dataset written to {report.destination} (full report in manifest.json)")
    elif report.empty_reason:
        lines.append(f"nothing written: no shoot was kept. {report.empty_reason}")
    else:
        lines.append("nothing written (--strict and problems found)")
    return "\n".join(lines)


def _prepare_destination(dst: Path, overwrite: bool) -> None:
    if dst.exists() and any(dst.iterdir()):
        if not overwrite:
            raise FileExistsError(f"{dst}: exists and is not empty (use --overwrite)")
        for name in ("images", "labels", "annotations", "analysis", "depth"):
            shutil.rmtree(dst / name, ignore_errors=True)
        for name in ("dataset.yaml", "manifest.json", CAMERA_FILE):
            (dst / name).unlink(missing_ok=True)
    for split in formats.SPLITS:
        (dst / "images" / split).mkdir(parents=True, exist_ok=True)
        (dst / "labels" / split).mkdir(parents=True, exist_ok=True)
    (dst / "annotations").mkdir(parents=True, exist_ok=True)


def _check_arguments(src: Path, dst: Path, options: ConvertOptions) -> None:
    if not src.is_dir():
        raise FileNotFoundError(f"{src}: no such folder")
    if src.resolve().is_relative_to(dst.resolve()):
        raise ValueError(f"{src} lies inside the destination {dst}: write the dataset to a "
                         "folder outside the Labelme files")
    if options.box_from not in (None, "keypoints"):
        raise ValueError(f"--box-from {options.box_from!r}: only 'keypoints' is supported")
    if options.default_class not in ("auto", *schema.CLASS_NAMES):
        raise ValueError(f"--default-class {options.default_class!r}: use auto, Bud1 or Bud2")


def _read_sources(files: list[Path], src: Path, options: ConvertOptions, progress: bool
                  ) -> tuple[list[LabelmeFile], list[Problem], dict[str, dict[str, Any]]]:
    """Every Labelme file parsed: the files with shoots to write, every problem found, and a
    manifest record per source file."""
    resolver = LabelResolver(options.label_map)
    grouping = options.grouping
    parsed_files: list[LabelmeFile] = []
    problems: list[Problem] = []
    source_records: dict[str, dict[str, Any]] = {}
    for path in progress_bar(files, enabled=progress, desc="reading Labelme files", unit="file"):
        parsed, image = read_labelme(path, src, resolver, grouping)
        problems.extend(parsed.problems)
        try:
            json_sha256 = _sha256(path.read_bytes())
        except OSError:  # unreadable: read_labelme reported it
            json_sha256 = None
        record = {"json": parsed.name, "json_sha256": json_sha256,
                  "image_from": parsed.image_from, "split": None}
        source_records[parsed.name] = record
        if image is None:
            continue
        had_shapes = any(p.action == "skipped" for p in parsed.problems)
        if had_shapes and len(parsed.shoots) == 0:
            problems.append(Problem(parsed.name, "file", NO_USABLE_SHOOT,
                                    "every shoot of the file was skipped; image left out"))
            continue
        parsed.mean_grey = mean_grey(image)
        record["image"] = _relative(parsed.image_path, src) if parsed.image_path else None
        record["image_sha256"] = _sha256(_image_bytes(parsed))
        parsed_files.append(parsed)
    return parsed_files, problems, source_records


def _assign_splits(parsed_files: list[LabelmeFile], source_records: dict[str, dict[str, Any]],
                   options: ConvertOptions) -> tuple[list[int], list[str]]:
    """Per file, its group (same photo, same pixels or same ``group_pattern`` key) and split;
    a group never straddles splits."""
    keys = []
    for parsed in parsed_files:
        item_keys = [_source_photo_key(parsed), "sha256:" + source_records[parsed.name][
            "image_sha256"]]
        pattern = pattern_key(options.group_pattern, parsed.json_path.stem)
        if pattern:
            item_keys.append(pattern)
        keys.append(item_keys)
    group_of = group_items(keys)
    splits = split_groups(group_of, [p.name for p in parsed_files], options.test_count,
                          options.test_ratio, options.val_ratio, options.seed)
    return group_of, splits


def _write_files(src: Path, dst: Path, parsed_files: list[LabelmeFile], splits: list[str],
                 stems: list[str], group_of: list[int],
                 source_records: dict[str, dict[str, Any]], progress: bool
                 ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Images, YOLO labels, depth maps and the COCO files of every split; the manifest's
    records of the images and depth maps written."""
    coco: dict[str, tuple[list, list]] = {split: ([], []) for split in formats.SPLITS}
    written_images, written_depths = [], []
    order = sorted(range(len(parsed_files)), key=lambda i: stems[i])
    for i in progress_bar(order, enabled=progress, desc="writing dataset", unit="image"):
        parsed, split = parsed_files[i], splits[i]
        stem = stems[i]
        image_rel = f"images/{split}/{stem}{parsed.image_suffix}"
        data = _image_bytes(parsed)
        (dst / image_rel).write_bytes(data)
        (dst / "labels" / split / f"{stem}.txt").write_text(
            formats.format_yolo_rows(parsed.shoots, parsed.width, parsed.height))
        images_list, annotations = coco[split]
        image_id = len(images_list) + 1
        images_list.append(formats.coco_image(
            image_id, Path(image_rel).name, parsed.width, parsed.height, parsed.mean_grey,
            source=parsed.name))
        annotations.extend(formats.coco_annotations(parsed.shoots, image_id,
                                                    len(annotations) + 1))
        record = source_records[parsed.name]
        record.update(group=group_of[i], split=split, output=image_rel,
                      output_sha256=_sha256(data), shoots=len(parsed.shoots))
        written_images.append({"file": image_rel, "split": split, "sha256": _sha256(data),
                               "source": parsed.name, "augmentation": None})
        depth_source = _source_depth(parsed)
        if depth_source is not None:
            depth_rel, depth_data = _copy_depth(depth_source, dst, split, stem)
            written_depths.append({"file": depth_rel, "split": split, "image": image_rel,
                                   "sha256": _sha256(depth_data),
                                   "source": _relative(depth_source, src)})
    for split, (images_list, annotations) in coco.items():
        formats.write_json(dst / "annotations" / f"{split}.json", formats.coco_document(
            images_list, annotations, f"yolopc {split} split converted from {src.resolve()}"))
    return written_images, written_depths


def convert_labelme(src: Path, dst: Path, options: ConvertOptions | None = None,
                    progress: bool = True) -> ConvertReport:
    """Convert the Labelme folder ``src`` into a dataset at ``dst``; see the module docstring."""
    options = options or ConvertOptions()
    src, dst = Path(src), Path(dst)
    _check_arguments(src, dst, options)
    files = find_labelme_files(src, exclude=dst.resolve())
    parsed_files, problems, source_records = _read_sources(files, src, options, progress)
    group_of, splits = _assign_splits(parsed_files, source_records, options)
    stems = output_stems([parsed.name for parsed in parsed_files])
    for parsed, stem in zip(parsed_files, stems):
        if stem != flat_stem(parsed.name):
            problems.append(Problem(parsed.name, "file", RENAMED_OUTPUT,
                                    f"another file flattens to the same output name; written as "
                                    f"{stem}", "kept"))
    images = Counter(splits)
    shoots = Counter(schema.CLASS_NAMES[c] for p in parsed_files for c in p.shoots.classes)
    report = ConvertReport(len(files), dict(images), {n: shoots.get(n, 0)
                                                       for n in schema.CLASS_NAMES},
                           problems, written=False, destination=dst)
    if options.strict and problems:
        return report
    if not sum(report.shoots.values()):
        report.empty_reason = why_empty(len(files), problems, src)
        return report

    _prepare_destination(dst, options.overwrite)
    written_images, written_depths = _write_files(src, dst, parsed_files, splits, stems,
                                                  group_of, source_records, progress)
    formats.write_dataset_yaml(dst, options.eval_oks_sigmas)
    if (src / CAMERA_FILE).is_file():
        shutil.copyfile(src / CAMERA_FILE, dst / CAMERA_FILE)
    manifest_options = asdict(options)
    manifest_options["eval_oks_sigmas"] = list(options.eval_oks_sigmas)
    formats.write_json(dst / "manifest.json", {
        "tool": "yolopc convert",
        "version": __version__,
        "source_root": str(src.resolve()),
        "options": manifest_options,
        "counts": {"files": len(files), "images": {s: images.get(s, 0) for s in formats.SPLITS},
                   "shoots": report.shoots, "problems": len(problems),
                   "skipped": report.skipped_shapes},
        "problem_summary": _summary_table(problems),
        "sources": list(source_records.values()),
        "images": written_images,
        "depth_maps": written_depths,
        "problems": [p.to_dict() for p in problems],
    })
    report.written = True
    return report
