"""YOLO txt labels (darknet / ultralytics), read into LabelledFrames.

Layout: either ultralytics' `<root>/images/<sub>/<name>.<ext>` with `<root>/labels/<sub>/<name>.txt` (the label
path is the image path with its last `images` folder replaced by `labels`), or `<name>.txt` beside each image
under `<root>`. An image without a label file has no objects (as ultralytics treats it; counted in notes); a
label file under labels/ without its image is a DatasetError naming both.

Class names, first found: the `names` option (a txt of one name per line, or a YAML with `names:`), else
`<root>/classes.txt`, `<root>/obj.names`, `<root>/data.yaml` (`names:` a list, or a dict index -> name).

Label line: `class cx cy w h`, the class an index into the names, the box centre and size normalised to the
image (0..1); pixel boxes use the image size read from the PNG / JPEG header (cv2 as a fallback). A line with
another field count (e.g. segmentation polygons), a class index out of range, or a value outside [0, 1] is a
DatasetError naming the file and line.

Class table (YOLO class name -> BoxLabel.label): COCO's names as in coco.py (car / bus / truck -> vehicle,
person -> pedestrian, traffic light -> traffic_light, stop sign -> stop) plus our own names, which map to
themselves: vehicle, pedestrian, traffic_light and the 15 sign names (classes.SIGN_CLASSES). Any other name
is dropped (""), counted in notes. Light colours are LIGHT_UNKNOWN (YOLO labels carry none).
"""
from __future__ import annotations

from pathlib import Path

from perception_nodes import classes
from perception_nodes.datasets import coco
from perception_nodes.datasets.types import BoxLabel, Dataset, DatasetError, LabelledFrame, finite_number

CLASS_MAP: dict[str, str] = {**coco.CLASS_MAP, **{name: name for name in classes.ALL_CLASSES}}
KINDS: dict[str, str] = {**coco.KINDS, "vehicle": "vehicle", "pedestrian": "person", "traffic_light": "traffic_light",
                         **{name: "sign" for name in classes.SIGN_CLASSES}}
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")
NAMES_FILES = ("classes.txt", "obj.names", "data.yaml")
_FIELDS = ("class", "cx", "cy", "w", "h")


def image_size(path: Path) -> tuple[int, int]:
    """(width, height) from a PNG / JPEG header without decoding; other files are decoded with cv2."""
    with open(path, "rb") as f:
        head = f.read(1 << 16)
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    if head[:2] == b"\xff\xd8":
        size = _jpeg_size(head)
        if size is not None:
            return size
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise DatasetError(path, "not a readable image (expected PNG / JPEG)")
    return image.shape[1], image.shape[0]


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    """Width, height from the first SOFn segment (None when it is not in `data`)."""
    i = 2
    while i + 9 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF or marker == 0x01 or 0xD0 <= marker <= 0xD8:   # fill byte / standalone markers
            i += 1 if marker == 0xFF else 2
            continue
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):   # SOF0..SOF15 (not DHT / JPG / DAC)
            return int.from_bytes(data[i + 7:i + 9], "big"), int.from_bytes(data[i + 5:i + 7], "big")
        i += 2 + int.from_bytes(data[i + 2:i + 4], "big")
    return None


def read_names(path: Path) -> dict[int, str]:
    """Class index -> name from a txt (one name per line) or a YAML with `names:`."""
    if path.suffix in (".yaml", ".yml"):
        import yaml

        try:
            names = (yaml.safe_load(path.read_text()) or {}).get("names")
        except (yaml.YAMLError, AttributeError) as err:
            raise DatasetError(path, f"expected a YAML mapping with names: ({err})") from None
        if isinstance(names, list):
            return {i: str(n) for i, n in enumerate(names)}
        if isinstance(names, dict) and all(isinstance(k, int) for k in names):
            return {k: str(n) for k, n in names.items()}
        raise DatasetError(path, "names: expected a list of class names or a dict index -> name")
    lines = [line.strip() for line in path.read_text().splitlines()]
    while lines and not lines[-1]:
        lines.pop()
    return dict(enumerate(lines))


def _names_file(root: Path, names: Path | None) -> Path:
    if names is not None:
        if not Path(names).is_file():
            raise DatasetError(names, "class-names file does not exist")
        return Path(names)
    for name in NAMES_FILES:
        if (root / name).is_file():
            return root / name
    raise DatasetError(root, f"no class-names file (expected {', '.join(NAMES_FILES)} in the root, or names=)")


def label_path_of(image_path: Path) -> Path:
    """Ultralytics' rule: the last `images` folder of the path -> `labels` (read() falls back to the txt beside
    the image when that file does not exist)."""
    parts = list(image_path.parts)
    for k in range(len(parts) - 2, -1, -1):
        if parts[k] == "images":
            parts[k] = "labels"
            break
    return Path(*parts).with_suffix(".txt")


def _number(path: Path, lineno: int, k: int, text: str) -> float:
    return finite_number(path, lineno, text, f"field {k + 1} ({_FIELDS[k]})")


def parse_line(path: Path, lineno: int, text: str, names: dict[int, str], size: tuple[int, int]
               ) -> tuple[str, tuple[float, float, float, float]]:
    """(class name, pixel box) of one `class cx cy w h` line."""
    fields = text.split()
    if len(fields) != 5:
        raise DatasetError(path, f"expected 5 space-separated fields (class cx cy w h), got {len(fields)}", lineno)
    index = _number(path, lineno, 0, fields[0])
    if index != int(index) or int(index) not in names:
        raise DatasetError(path, f"class index {fields[0]} out of range (expected an integer 0..{max(names)})",
                           lineno)
    cx, cy, w, h = (_number(path, lineno, k, fields[k]) for k in range(1, 5))
    for k, value in enumerate((cx, cy, w, h), 1):
        if not 0.0 <= value <= 1.0:
            raise DatasetError(path, f"{_FIELDS[k]} = {value:g}, expected a normalised value in [0, 1]", lineno)
    if w <= 0 or h <= 0:
        raise DatasetError(path, f"w h = {w:g} {h:g}: expected a box with x_max > x_min and y_max > y_min", lineno)
    width, height = size
    box = ((cx - w / 2) * width, (cy - h / 2) * height, (cx + w / 2) * width, (cy + h / 2) * height)
    return names[int(index)], box


def _read_frame(image_path: Path, label_path: Path, names: dict[int, str], dropped: dict[str, int]
                ) -> list[BoxLabel]:
    lines = label_path.read_text().splitlines()
    size = image_size(image_path) if any(line.strip() for line in lines) else (0, 0)
    objects = []
    for lineno, line in enumerate(lines, 1):
        if not line.strip():
            continue
        name, box = parse_line(label_path, lineno, line, names, size)
        if CLASS_MAP.get(name, ""):
            objects.append(coco.make_label(box, name, CLASS_MAP[name], KINDS[name]))
        else:
            dropped[name] = dropped.get(name, 0) + 1
    return objects


def read(path: Path, names: Path | None = None) -> Dataset:
    """Read a YOLO dataset folder; see the module docstring."""
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(root, "expected a folder of images with YOLO txt labels")
    names_path = _names_file(root, names)
    index_names = read_names(names_path)
    if not index_names:
        raise DatasetError(names_path, "no class names")
    image_root = root / "images" if (root / "images").is_dir() else root
    images = sorted(p for p in image_root.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
    frames, dropped, unlabelled, used = [], {}, 0, set()
    for image_path in images:
        label_path = label_path_of(image_path)
        if not label_path.is_file():
            label_path = image_path.with_suffix(".txt")
        objects: list[BoxLabel] = []
        if label_path.is_file():
            used.add(label_path)
            objects = _read_frame(image_path, label_path, index_names, dropped)
        else:
            unlabelled += 1
        frames.append(LabelledFrame(name=image_path.relative_to(image_root).with_suffix("").as_posix(),
                                    image_path=image_path, objects=objects, meta={"label_path": label_path}))
    labels_root = label_path_of(image_root / "x.jpg").parent
    if labels_root != image_root and labels_root.is_dir():
        orphan = next((p for p in sorted(labels_root.rglob("*.txt")) if p not in used), None)
        if orphan is not None:
            raise DatasetError(orphan, f"no image for this label file (expected it under {image_root} with suffix "
                                       f"{' / '.join(IMAGE_SUFFIXES)})")
    notes = [f"class names from {names_path}"]
    if unlabelled:
        notes.append(f"{unlabelled} images have no label file: read as having no objects")
    if dropped:
        notes.append("dropped boxes of classes we do not use: "
                     + ", ".join(f"{k} {n}" for k, n in sorted(dropped.items())))
    class_map = {name: CLASS_MAP.get(name, "") for name in index_names.values()}
    return Dataset(format="yolo", root=root, frames=frames, tasks=("detection",), class_map=class_map, notes=notes)
