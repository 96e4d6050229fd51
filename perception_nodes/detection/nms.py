"""Class-aware non-maximum suppression in torch (torchvision is not available here).

Mirrors yolov5 utils/general.non_max_suppression: obj > conf, score = cls * obj, best class
per box with score > conf, boxes offset per class by 7680 px so classes never suppress each
other, at most `max_nms` candidates in, `max_det` out.
"""
from __future__ import annotations

import torch

from perception_nodes.detection.decode import box_iou, xywh_to_xyxy

CLASS_OFFSET = 7680.0  # max_wh: larger than any image side
MAX_NMS = 30000


def nms(boxes: torch.Tensor, scores: torch.Tensor, iou_thres: float, max_keep: int | None = None) -> torch.Tensor:
    """Greedy NMS: indices of kept boxes by descending score; suppress IoU > iou_thres.

    Stops after `max_keep` boxes (same result as truncating the full answer).
    """
    if boxes.numel() == 0:
        return torch.zeros(0, dtype=torch.long)
    order = scores.argsort(descending=True)
    boxes = boxes[order]
    keep: list[int] = []
    alive = torch.ones(len(order), dtype=torch.bool)
    # one vectorised IoU row per kept box: O(n * kept) instead of an n x n matrix
    for i in range(len(order)):
        if not alive[i]:
            continue
        keep.append(i)
        if max_keep is not None and len(keep) >= max_keep:
            break
        rest = alive.nonzero().squeeze(1)
        rest = rest[rest > i]
        if rest.numel() == 0:
            break
        iou = box_iou(boxes[i:i + 1], boxes[rest])[0]
        alive[rest[iou > iou_thres]] = False
    return order[torch.tensor(keep, dtype=torch.long)]


def non_max_suppression(pred: torch.Tensor, conf_thres: float | torch.Tensor = 0.25,
                        iou_thres: float = 0.45, max_det: int = 1000,
                        agnostic: bool = False) -> list[torch.Tensor]:
    """[bs, N, 5+nc] decoded predictions -> per image (n, 6) [x1, y1, x2, y2, score, class].

    conf_thres may be a tensor [nc] (per-class thresholds, e.g. signs stricter than objects);
    candidates then pass the smallest one at the objectness gate.
    """
    nc = pred.shape[2] - 5
    per_class = torch.as_tensor(conf_thres, dtype=pred.dtype).expand(nc)
    gate = float(per_class.min())
    out = []
    for x in pred:
        x = x[x[:, 4] > gate]
        if not x.shape[0]:
            out.append(torch.zeros((0, 6), dtype=pred.dtype))
            continue
        cls = x[:, 5:] * x[:, 4:5]
        conf, j = cls.max(1)
        ok = conf > per_class[j]
        det = torch.cat((xywh_to_xyxy(x[ok, :4]), conf[ok, None], j[ok, None].to(x.dtype)), 1)
        det = det[det[:, 4].argsort(descending=True)[:MAX_NMS]]
        offset = det[:, 5:6] * (0.0 if agnostic else CLASS_OFFSET)
        keep = nms(det[:, :4] + offset, det[:, 4], iou_thres, max_det)
        out.append(det[keep])
    return out
