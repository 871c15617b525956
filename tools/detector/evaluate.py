"""Evaluate the person detector on an exported dataset (``python -m sim_bridge.dataset``).

``python -m tools.detector.evaluate --data DIR [--weights PT] [--threshold T]`` prints
precision and recall at IoU 0.5, overall, per world and per distance band (2–5, 5–10,
10–15 m), and the median ms/frame of ``PersonDetector.detect`` on ONE core
(``torch.set_num_threads(1)``), resize included.

Matching rule per frame (at most one person): detections are taken best score first; the first
with IoU ≥ 0.5 with a 'person' box is a true positive; a detection overlapping an 'ignore' box
(IoU ≥ 0.3 or ≥ 50 % of the detection inside it) is skipped; every other detection is a false
positive. Recall = TP / #'person' boxes, precision = TP / (TP + FP). A false positive is
attributed to the frame's world and, if the frame has a person, its distance band.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import dataclass, field

import numpy as np

BANDS_M = ((2.0, 5.0), (5.0, 10.0), (10.0, 15.0))
"""Distance bands of the report, metres (lower inclusive, upper exclusive; 15 m inclusive)."""


def read_labels(data_dir: str | os.PathLike) -> list[dict]:
    """The ``labels.jsonl`` records of an exported dataset, in file order."""
    with open(os.path.join(os.fspath(data_dir), "labels.jsonl")) as fh:
        return [json.loads(line) for line in fh if line.strip()]


def load_images(data_dir: str | os.PathLike, records: list[dict]) -> list[np.ndarray]:
    """Decode every record's JPEG → list of RGB uint8 (H, W, 3)."""
    import cv2
    out = []
    for r in records:
        bgr = cv2.imread(os.path.join(os.fspath(data_dir), r["file"]), cv2.IMREAD_COLOR)
        if bgr is None:
            raise FileNotFoundError(r["file"])
        out.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    return out


def iou(a, b) -> float:
    """IoU of two (x0, y0, x1, y1) boxes."""
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    ua = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / ua if ua > 0 else 0.0


def _inside_frac(det, box) -> float:
    ix = max(0.0, min(det[2], box[2]) - max(det[0], box[0]))
    iy = max(0.0, min(det[3], box[3]) - max(det[1], box[1]))
    area = max(1e-9, (det[2] - det[0]) * (det[3] - det[1]))
    return ix * iy / area


def match_frame(record: dict, boxes: list, iou_thr: float = 0.5) -> tuple[int, int, int]:
    """(tp, fp, n_gt) for one frame; ``boxes`` are detections sorted best first."""
    status, gt = record["status"], record["box"]
    tp = fp = 0
    for b in boxes:
        if status == "person" and tp == 0 and iou(b, gt) >= iou_thr:
            tp = 1
        elif gt is not None and status != "none" and (iou(b, gt) >= 0.3
                                                       or _inside_frac(b, gt) >= 0.5):
            continue  # a duplicate on the person, or a detection of an 'ignore' person
        else:
            fp += 1
    return tp, fp, int(status == "person")


@dataclass
class Tally:
    """Running TP / FP / GT counts."""

    tp: int = 0
    fp: int = 0
    gt: int = 0
    frames: int = 0

    def add(self, tp: int, fp: int, gt: int) -> None:
        """Add one frame's counts."""
        self.tp += tp
        self.fp += fp
        self.gt += gt
        self.frames += 1

    @property
    def precision(self) -> float:
        """TP / (TP + FP); 1 when nothing was detected."""
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else 1.0

    @property
    def recall(self) -> float:
        """TP / GT; 1 when there is no ground truth."""
        return self.tp / self.gt if self.gt else 1.0


@dataclass
class Report:
    """Tallies overall, per world and per distance band."""

    overall: Tally = field(default_factory=Tally)
    worlds: dict = field(default_factory=dict)
    bands: dict = field(default_factory=dict)
    ms_median: float | None = None

    def add(self, record: dict, counts: tuple[int, int, int]) -> None:
        """Account one frame."""
        self.overall.add(*counts)
        self.worlds.setdefault(record["world"], Tally()).add(*counts)
        d = record.get("distance_m")
        if record["status"] == "person" and d is not None:
            for lo, hi in BANDS_M:
                if lo <= d < hi or (hi == BANDS_M[-1][1] and d == hi):
                    self.bands.setdefault(f"{lo:g}-{hi:g} m", Tally()).add(*counts)

    def table(self) -> str:
        """A Markdown table of the report."""
        rows = [("all", self.overall)] + sorted(self.worlds.items()) + list(
            sorted(self.bands.items(), key=lambda kv: float(kv[0].split("-")[0])))
        lines = ["| subset | frames | persons | TP | FP | precision | recall |",
                 "|---|---:|---:|---:|---:|---:|---:|"]
        for name, t in rows:
            lines.append(f"| {name} | {t.frames} | {t.gt} | {t.tp} | {t.fp} | "
                         f"{t.precision:.3f} | {t.recall:.3f} |")
        if self.ms_median is not None:
            lines.append(f"\nmedian detect() time, 1 thread: {self.ms_median:.2f} ms/frame")
        return "\n".join(lines)

    def as_dict(self) -> dict:
        """JSON-friendly summary."""
        def td(t):
            return {"frames": t.frames, "persons": t.gt, "tp": t.tp, "fp": t.fp,
                    "precision": round(t.precision, 4), "recall": round(t.recall, 4)}
        return {"overall": td(self.overall),
                "worlds": {k: td(v) for k, v in self.worlds.items()},
                "bands": {k: td(v) for k, v in self.bands.items()},
                "ms_median_1thread": self.ms_median}


def evaluate(records: list[dict], boxes_per_frame: list[list]) -> Report:
    """Report for detections ``boxes_per_frame[i]`` (best first) of ``records[i]``."""
    rep = Report()
    for r, b in zip(records, boxes_per_frame):
        rep.add(r, match_frame(r, b))
    return rep


def main(argv=None) -> None:
    """CLI entry (see module docstring)."""
    ap = argparse.ArgumentParser(description="Evaluate the person detector on a dataset.")
    ap.add_argument("--data", required=True, help="dataset directory (labels.jsonl, images/)")
    ap.add_argument("--weights", default=None, help="weights file (default: shipped)")
    ap.add_argument("--threshold", type=float, default=None, help="score threshold override")
    ap.add_argument("--json", default=None, help="also write the report as JSON here")
    args = ap.parse_args(argv)

    import torch
    from tqdm import tqdm

    from agent.perception.detector import DetectorConfig, PersonDetector
    torch.set_num_threads(1)
    det = PersonDetector(DetectorConfig(weights_path=args.weights,
                                        score_threshold=args.threshold))
    records = read_labels(args.data)
    images = load_images(args.data, records)
    for im in images[:10]:
        det.detect(im)  # warm-up
    boxes, times = [], []
    for im in tqdm(images, desc="detect", unit="frame"):
        t0 = time.perf_counter()
        dets = det.detect(im)
        times.append(time.perf_counter() - t0)
        boxes.append([d.box_px for d in dets])
    rep = evaluate(records, boxes)
    rep.ms_median = 1e3 * float(np.median(times))
    print(f"data={args.data} frames={len(records)} threshold={det.score_threshold:.3f} "
          f"input={det.input_size}px IoU>=0.5")
    print(rep.table())
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rep.as_dict(), fh, indent=1)


if __name__ == "__main__":
    main()
