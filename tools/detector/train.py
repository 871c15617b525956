"""Train the person detector on an exported dataset (``python -m sim_bridge.dataset``).

``python -m tools.detector.train --data DIR --out agent/perception/weights/person_detector.pt
--epochs E`` trains :class:`~agent.perception.detector.PersonNet` (CenterNet losses: penalty-
reduced focal loss on a Gaussian centre heatmap, L1 on the sub-cell offset and the log box
size at the centre cell; cells inside 'ignore' boxes carry no heatmap loss), with horizontal
flips and brightness / contrast / per-channel gain jitter, a fixed seed, AdamW + cosine
learning rate. 10 % of the frames (whole layouts) are held out to choose the score threshold
(best F1 at IoU 0.5). Writes the weights (``state_dict`` + ``meta``) and ``<out>.json`` with
the metadata (input size, stride, threshold, data stats, validation metrics).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from agent.perception.detector import STRIDE, PersonNet, decode

from .evaluate import evaluate, load_images, read_labels


def prepare(data_dirs, input_size: int):
    """Dataset(s) → (images uint8 (N, S, S, 3), boxes float32 (N, 4) in S-px coords (nan if
    none), status codes int8 (N,) 0 none / 1 person / 2 ignore, records)."""
    if isinstance(data_dirs, (str, os.PathLike)):
        data_dirs = [data_dirs]
    recs, imgs = [], []
    for d in data_dirs:
        r = read_labels(d)
        imgs += load_images(d, r)
        recs += r
    x = np.empty((len(recs), input_size, input_size, 3), np.uint8)
    boxes = np.full((len(recs), 4), np.nan, np.float32)
    status = np.zeros(len(recs), np.int8)
    for i, (r, im) in enumerate(zip(recs, imgs)):
        x[i] = cv2.resize(im, (input_size, input_size), interpolation=cv2.INTER_AREA)
        if r["box"] is not None:
            sx, sy = input_size / r["width"], input_size / r["height"]
            b = r["box"]
            boxes[i] = (b[0] * sx, b[1] * sy, b[2] * sx, b[3] * sy)
        status[i] = {"none": 0, "person": 1, "ignore": 2}[r["status"]]
    return x, boxes, status, recs


def make_targets(boxes: np.ndarray, status: np.ndarray, grid: int):
    """Per-image CenterNet targets for a batch → dict of tensors (heat (B,1,G,G), weight
    (B,1,G,G), reg mask (B,G,G) bool (centre cell), offset (B,2,G,G), log size (B,2,G,G),
    size weight (B,G,G): the centre cell 1 and its 3×3 neighbours the Gaussian value, so a
    peak one cell off still gets a trained size; box (B,4,G,G) the target box in cells at
    the centre cell)."""
    b = len(boxes)
    heat = np.zeros((b, 1, grid, grid), np.float32)
    wgt = np.ones((b, 1, grid, grid), np.float32)
    mask = np.zeros((b, grid, grid), bool)
    off = np.zeros((b, 2, grid, grid), np.float32)
    lsz = np.zeros((b, 2, grid, grid), np.float32)
    szw = np.zeros((b, grid, grid), np.float32)
    box = np.zeros((b, 4, grid, grid), np.float32)
    ys, xs = np.mgrid[0:grid, 0:grid].astype(np.float32)
    for i in range(b):
        if status[i] == 0:
            continue
        x0, y0, x1, y1 = boxes[i] / STRIDE
        if status[i] == 2:
            gx0, gy0 = int(max(0, math.floor(x0))), int(max(0, math.floor(y0)))
            gx1, gy1 = int(min(grid, math.ceil(x1))), int(min(grid, math.ceil(y1)))
            wgt[i, 0, gy0:gy1, gx0:gx1] = 0.0
            continue
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        w, h = max(x1 - x0, 0.25), max(y1 - y0, 0.25)
        ix, iy = min(grid - 1, int(cx)), min(grid - 1, int(cy))
        sx, sy = max(0.5, w / 6.0), max(0.5, h / 6.0)
        g = np.exp(-((xs - ix) ** 2) / (2 * sx * sx) - ((ys - iy) ** 2) / (2 * sy * sy))
        heat[i, 0] = np.maximum(heat[i, 0], g)
        heat[i, 0, iy, ix] = 1.0
        mask[i, iy, ix] = True
        off[i, :, iy, ix] = (cx - ix, cy - iy)
        box[i, :, iy, ix] = (cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                jy, jx = iy + dy, ix + dx
                if 0 <= jy < grid and 0 <= jx < grid:
                    szw[i, jy, jx] = 1.0 if dx == dy == 0 else float(g[jy, jx])
                    lsz[i, :, jy, jx] = (math.log(w), math.log(h))
    return {k: torch.from_numpy(v) for k, v in
            dict(heat=heat, wgt=wgt, mask=mask, off=off, lsz=lsz, szw=szw, box=box).items()}


def augment(x: np.ndarray, boxes: np.ndarray, rng: np.random.Generator):
    """Flip half the batch horizontally, jitter brightness / contrast / channel gains.
    x: uint8 (B, S, S, 3) → float32 tensor (B, 3, S, S) in [0, 1]; boxes flipped in place copy."""
    b, s = x.shape[0], x.shape[1]
    boxes = boxes.copy()
    flip = rng.uniform(size=b) < 0.5
    x = x.copy()
    x[flip] = x[flip, :, ::-1]
    bx = boxes[flip]
    boxes[flip, 0], boxes[flip, 2] = s - bx[:, 2], s - bx[:, 0]
    t = torch.from_numpy(x).permute(0, 3, 1, 2).float().div_(255.0)
    gain = torch.from_numpy(rng.uniform(0.65, 1.35, (b, 1, 1, 1)).astype(np.float32))
    cgain = torch.from_numpy(rng.uniform(0.9, 1.1, (b, 3, 1, 1)).astype(np.float32))
    con = torch.from_numpy(rng.uniform(0.7, 1.3, (b, 1, 1, 1)).astype(np.float32))
    mean = t.mean(dim=(1, 2, 3), keepdim=True)
    t = ((t - mean) * con + mean) * gain * cgain
    noise = rng.uniform(size=b) < 0.3
    if noise.any():
        t[noise] += 0.02 * torch.randn_like(t[noise])
    return t.clamp_(0.0, 1.0), boxes


def losses(outputs, tg):
    """CenterNet losses → (total, dict of parts)."""
    heat_l, off_p, size_p = outputs
    p = torch.sigmoid(heat_l).clamp(1e-4, 1 - 1e-4)
    pos = (tg["heat"] >= 1.0).float()
    neg_w = (1 - tg["heat"]) ** 4
    lpos = -(torch.log(p) * (1 - p) ** 2 * pos)
    lneg = -(torch.log(1 - p) * p ** 2 * neg_w * (1 - pos))
    npos = pos.sum().clamp(min=1.0)
    l_heat = ((lpos + lneg) * tg["wgt"]).sum() / npos
    m = tg["mask"]
    if m.any():
        off_sel = off_p.permute(0, 2, 3, 1)[m]
        size_sel = size_p.permute(0, 2, 3, 1)[m]
        l_off = F.l1_loss(off_sel, tg["off"].permute(0, 2, 3, 1)[m])
        sw = tg["szw"]
        l_size = ((size_p - tg["lsz"]).abs().sum(1) * sw).sum() / (2 * sw.sum())
        # GIoU of the decoded centre-cell box (in cells; cell origin cancels out)
        wh = torch.exp(size_sel.clamp(-6, 6))
        pb = torch.cat([off_sel - wh / 2, off_sel + wh / 2], 1)
        cell = m.nonzero()[:, 1:].flip(1).float()  # (x, y) of each centre cell
        tb = tg["box"].permute(0, 2, 3, 1)[m] - cell.repeat(1, 2)
        l_giou = (1 - _giou(pb, tb)).mean()
    else:
        l_off = l_size = l_giou = heat_l.sum() * 0
    total = l_heat + l_off + 2.0 * l_size + 2.0 * l_giou
    return total, {"heat": float(l_heat), "off": float(l_off), "size": float(l_size),
                   "giou": float(l_giou)}


def _giou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Generalised IoU of matching (N, 4) (x0, y0, x1, y1) boxes → (N,)."""
    iw = (torch.min(a[:, 2], b[:, 2]) - torch.max(a[:, 0], b[:, 0])).clamp(min=0)
    ih = (torch.min(a[:, 3], b[:, 3]) - torch.max(a[:, 1], b[:, 1])).clamp(min=0)
    inter = iw * ih
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a + area_b - inter
    cw = torch.max(a[:, 2], b[:, 2]) - torch.min(a[:, 0], b[:, 0])
    ch = torch.max(a[:, 3], b[:, 3]) - torch.min(a[:, 1], b[:, 1])
    hull = (cw * ch).clamp(min=1e-6)
    iou = inter / union.clamp(min=1e-6)
    return iou - (hull - union) / hull


def predict_boxes(net, x: np.ndarray, threshold: float, scale: float, batch: int = 128):
    """Detections (boxes best first, scores) per image of uint8 (N, S, S, 3)."""
    net.eval()
    out = []
    with torch.inference_mode():
        for i in range(0, len(x), batch):
            t = torch.from_numpy(x[i:i + batch]).permute(0, 3, 1, 2).float().div_(255.0)
            h, o, s = net(t)
            for k in range(len(t)):
                d = decode(h[k:k + 1], o[k:k + 1], s[k:k + 1], threshold, 5, scale, scale)
                out.append(d)
    return out


def choose_threshold(recs, dets) -> tuple[float, dict]:
    """Score threshold with the best F1 on validation detections (made at a low threshold)."""
    best = (-1.0, 0.3, None)
    for thr in np.arange(0.1, 0.91, 0.05):
        rep = evaluate(recs, [[d.box_px for d in ds if d.score >= thr] for ds in dets])
        p, r = rep.overall.precision, rep.overall.recall
        f1 = 2 * p * r / (p + r) if p + r else 0.0
        if f1 > best[0]:
            best = (f1, float(thr), rep)
    return best[1], best[2].as_dict()


def main(argv=None) -> None:
    """CLI entry (see module docstring)."""
    ap = argparse.ArgumentParser(description="Train the person detector.")
    ap.add_argument("--data", required=True, nargs="+",
                    help="dataset directory(ies) from sim_bridge.dataset")
    ap.add_argument("--out", default="agent/perception/weights/person_detector.pt")
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--width", type=int, default=16, help="network channel width")
    ap.add_argument("--input-size", type=int, default=160)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--minutes", type=float, default=None,
                    help="time-based schedule: warm-up + cosine LR over this many minutes of "
                         "training, then stop (--epochs is then an upper bound)")
    ap.add_argument("--init", default=None, help="start from these weights (fine-tuning)")
    ap.add_argument("--far-weight", type=float, default=1.0,
                    help="sampling weight of frames with a 'person' at >= 10 m (others 1)")
    ap.add_argument("--max-minutes", type=float, default=None,
                    help="stop early (after the current epoch) past this training time")
    args = ap.parse_args(argv)
    from tqdm import tqdm

    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(args.seed)
    s = args.input_size
    x, boxes, status, recs = prepare(args.data, s)
    layouts = np.array([r["world_seed"] for r in recs])
    uniq = np.unique(layouts)
    val_layouts = set(rng.choice(uniq, max(1, len(uniq) // 10), replace=False).tolist())
    val = np.array([lay in val_layouts for lay in layouts])
    tr_idx = np.nonzero(~val)[0]
    va_idx = np.nonzero(val)[0]
    grid = s // STRIDE
    net = PersonNet(args.width)
    if args.init:
        net.load_state_dict(torch.load(args.init, map_location="cpu",
                                       weights_only=True)["state_dict"])
    far = np.array([r["status"] == "person" and (r.get("distance_m") or 0) >= 10.0
                    for r in recs])
    samp_p = np.where(far[tr_idx], args.far_weight, 1.0)
    samp_p /= samp_p.sum()
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=1e-4)
    steps_per_epoch = len(tr_idx) // args.batch
    total_steps = args.epochs * steps_per_epoch
    if args.minutes is None:
        sched = torch.optim.lr_scheduler.OneCycleLR(opt, args.lr, total_steps=total_steps,
                                                    pct_start=0.1)
    t_start = time.time()
    epochs_done, steps_done, done = 0, 0, False
    for ep in range(args.epochs):
        net.train()
        perm = (rng.permutation(tr_idx) if args.far_weight == 1.0 else
                rng.choice(tr_idx, len(tr_idx), replace=True, p=samp_p))
        bar = tqdm(range(steps_per_epoch), desc=f"epoch {ep + 1}/{args.epochs}", unit="batch",
                   mininterval=10)
        for k in bar:
            if args.minutes is not None:  # LR from the elapsed fraction of the time budget
                frac = (time.time() - t_start) / (60 * args.minutes)
                if frac >= 1.0:
                    done = True
                    break
                lr = args.lr * (frac / 0.08 if frac < 0.08 else
                                0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * (frac - 0.08) / 0.92)))
                for grp in opt.param_groups:
                    grp["lr"] = lr
            idx = perm[k * args.batch:(k + 1) * args.batch]
            t, bx = augment(x[idx], boxes[idx], rng)
            tg = make_targets(bx, status[idx], grid)
            loss, parts = losses(net(t), tg)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if args.minutes is None:
                sched.step()
            steps_done += 1
            if k % 10 == 0:
                bar.set_postfix(loss=f"{float(loss):.3f}", **{k2: f"{v:.3f}"
                                                            for k2, v in parts.items()})
        bar.close()
        if done:
            break
        epochs_done = ep + 1
        if args.max_minutes is not None and time.time() - t_start > 60 * args.max_minutes:
            print(f"stopping after epoch {epochs_done}: time budget reached")
            break
    train_s = time.time() - t_start
    scale = recs[0]["width"] / s
    dets = predict_boxes(net, x[va_idx], 0.1, scale)
    thr, val_metrics = choose_threshold([recs[i] for i in va_idx], dets)
    print(f"validation ({len(va_idx)} frames): threshold {thr:.2f}  "
          f"P {val_metrics['overall']['precision']:.3f} R {val_metrics['overall']['recall']:.3f}")
    meta = {
        "format": 1, "arch": "PersonNet", "width": args.width, "input_size": s,
        "stride": STRIDE, "score_threshold": thr,
        "train": {"data": [os.path.abspath(d) for d in args.data], "frames": int(len(tr_idx)),
                  "val_frames": int(len(va_idx)),
                  "person": int((status[tr_idx] == 1).sum()),
                  "ignore": int((status[tr_idx] == 2).sum()),
                  "none": int((status[tr_idx] == 0).sum()),
                  "epochs": round(steps_done / steps_per_epoch, 2), "steps": steps_done,
                  "minutes_budget": args.minutes, "batch": args.batch, "lr": args.lr, "seed": args.seed,
                  "init": args.init, "far_weight": args.far_weight,
                  "seconds": round(train_s, 1), "threads": args.threads},
        "val_metrics": val_metrics,
        "params": int(sum(p.numel() for p in net.parameters())),
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().clone() for k, v in net.state_dict().items()}
    torch.save({"state_dict": state, "meta": meta}, out)
    with open(out.with_suffix(".json"), "w") as fh:
        json.dump(meta, fh, indent=1)
    print(f"wrote {out} ({out.stat().st_size / 1024:.0f} KiB) and {out.with_suffix('.json')}")


if __name__ == "__main__":
    main()
