#!/usr/bin/env python3
"""Trains the synthetic-overhead-image U-Net (paper section IV-B) on datasets written by
`oislam dataset`, evaluates it on the validation world, and exports it to ONNX.

Inputs: two channels, 128 x 256 (candidate overhead image carved at the estimate, CFAR image).
Output: two-class softmax, the static structure as seen from the sonar's true pose.

    python3 models/train/train.py --train out/datasets/train-marina out/datasets/train-pier \
        --val out/datasets/val-marina --out models/
    python3 models/train/train.py --quick --train DIR --val DIR --out DIR   # CI: under 2 minutes

Writes to --out: the ONNX model, metrics.json (settings, timings, AUC with and without
augmentation when both are trained), roc.png, and for --quick the reference inputs and outputs
of Python onnxruntime that the Rust test compares ort against.
"""

import argparse
import json
import os
import platform
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F


def conv_block(cin, cout, dropout):
    layers = [
        nn.Conv2d(cin, cout, 3, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    ]
    if dropout > 0:
        layers.append(nn.Dropout2d(dropout))
    return nn.Sequential(*layers)


class UNet(nn.Module):
    """A U-Net with dropout that works at half the input resolution: a stride-2 stem, `levels`
    levels of two 3x3 convolutions (widths base, 2 base, ...), transposed-convolution
    up-sampling with skip connections, and a bilinear step back to the input grid. The output
    cells are then 0.23 m, against the 0.5 m voxel the outlines are thinned to afterwards, and
    the network costs a quarter of a full-resolution one."""

    def __init__(self, base=8, levels=4, dropout=0.1):
        super().__init__()
        widths = [base * 2**i for i in range(levels)]
        self.stem = nn.Sequential(
            nn.Conv2d(2, base, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(base), nn.ReLU(inplace=True)
        )
        self.down = nn.ModuleList()
        cin = base
        for i, w in enumerate(widths):
            self.down.append(conv_block(cin, w, dropout if i == levels - 1 else 0.0))
            cin = w
        self.up = nn.ModuleList()
        self.merge = nn.ModuleList()
        for w in reversed(widths[:-1]):
            self.up.append(nn.ConvTranspose2d(cin, w, 2, stride=2))
            self.merge.append(conv_block(2 * w, w, 0.0))
            cin = w
        self.head = nn.Conv2d(cin, 2, 1)

    def logits(self, x):
        size = x.shape[-2:]
        x = self.stem(x)
        skips = []
        for i, block in enumerate(self.down):
            if i > 0:
                x = F.max_pool2d(x, 2)
            x = block(x)
            skips.append(x)
        for up, merge, skip in zip(self.up, self.merge, reversed(skips[:-1])):
            x = merge(torch.cat([up(x), skip], dim=1))
        return F.interpolate(self.head(x), size=size, mode="bilinear", align_corners=False)

    def forward(self, x):
        return torch.softmax(self.logits(x), dim=1)


def load(directory):
    """A dataset of `oislam dataset`: inputs (N, 2, H, W) u8, labels (N, H, W) u8, fan (H, W)."""
    inputs = np.load(os.path.join(directory, "inputs.npy"), mmap_mode="r")
    labels = np.load(os.path.join(directory, "labels.npy"), mmap_mode="r")
    fan = np.load(os.path.join(directory, "fan.npy"))
    if inputs.shape[0] != labels.shape[0] or inputs.shape[2:] != labels.shape[1:]:
        raise SystemExit(f"{directory}: inputs {inputs.shape} and labels {labels.shape} disagree")
    return np.asarray(inputs), np.asarray(labels), fan


def augment(x, y, w, rng, speckle_sigma):
    """Random port-starboard flips (the fan is symmetric, so a mirrored sample is a real one;
    a range flip would put the sonar at the far edge) and Gaussian speckle noise on the inputs
    (x + x * n, n ~ N(0, sigma)). The cell weights `w` are flipped with the label."""
    flip = torch.from_numpy(rng.random(x.shape[0]) < 0.5)
    x = torch.where(flip[:, None, None, None], x.flip(-1), x)
    y = torch.where(flip[:, None, None], y.flip(-1), y)
    w = torch.where(flip[:, None, None], w.flip(-1), w)
    noise = torch.from_numpy(rng.normal(0.0, speckle_sigma, size=x.shape).astype(np.float32))
    return x + x * noise, y, w


def structure_probability(model, inputs, batch=64):
    model.eval()
    out = []
    with torch.no_grad():
        for i in range(0, inputs.shape[0], batch):
            x = torch.from_numpy(inputs[i : i + batch].astype(np.float32))
            out.append(model(x)[:, 1].numpy())
    return np.concatenate(out)


def roc(scores, labels):
    """ROC curve and AUC of `scores` for binary `labels` (ties handled by grouping)."""
    order = np.argsort(-scores, kind="stable")
    s, l = scores[order], labels[order].astype(np.float64)
    distinct = np.r_[np.nonzero(np.diff(s))[0], s.size - 1]
    tp = np.cumsum(l)[distinct]
    fp = (distinct + 1) - tp
    tpr = np.r_[0.0, tp / max(tp[-1], 1.0)]
    fpr = np.r_[0.0, fp / max(fp[-1], 1.0)]
    return fpr, tpr, float(np.trapezoid(tpr, fpr))


def plot_roc(curves, title, path):
    """A PNG of ROC curves: (name, fpr, tpr, auc) each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 5))
    for name, fpr, tpr, auc in curves:
        step = max(1, fpr.size // 4000)
        ax.plot(fpr[::step], tpr[::step], label=f"{name} (AUC {auc:.3f})")
    ax.plot([0, 1], [0, 1], ":", color="grey")
    ax.set_xlabel("false positive rate")
    ax.set_ylabel("true positive rate")
    ax.set_title(title, fontsize=10)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def evaluate(model, val_inputs, val_labels, fan):
    """ROC inside the fan (where the sonar speaks) over the validation world."""
    p = structure_probability(model, val_inputs)
    inside = fan.astype(bool)
    return roc(p[:, inside].ravel(), val_labels[:, inside].ravel())


def train(args, train_inputs, train_labels, augmentation, log, after_epoch=None):
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    model = UNet(args.base, args.levels, args.dropout)
    opt = torch.optim.Adam(model.parameters(), lr=args.lr)
    n = train_inputs.shape[0]
    steps = 0
    start = time.time()
    for epoch in range(args.epochs):
        model.train()
        order = rng.permutation(n)
        total = 0.0
        for i in range(0, n - args.batch + 1, args.batch):
            idx = np.sort(order[i : i + args.batch])
            x = torch.from_numpy(train_inputs[idx].astype(np.float32))
            y = torch.from_numpy(train_labels[idx].astype(np.int64))
            # Cells where the label differs from the candidate are where the structure moved:
            # the few cells that say how far, outnumbered by those that agree anyway.
            moved = (train_inputs[idx][:, 0] > 0) != (train_labels[idx] > 0)
            w = torch.from_numpy(1.0 + args.moved_weight * moved.astype(np.float32))
            if augmentation:
                x, y, w = augment(x, y, w, rng, args.speckle_sigma)
            logits = model.logits(x)
            loss = (F.cross_entropy(logits, y, reduction="none") * w).mean()
            if args.boundary_weight > 0:
                # The boundary loss: structure drawn where the label has none costs by how far
                # it is from the label's structure, so a half-moved outline costs by the
                # distance still to go, not by its few cells.
                p = torch.softmax(logits, dim=1)[:, 1]
                loss = loss + args.boundary_weight * (p * signed_distance(y, args.boundary_cells)).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * x.shape[0]
            steps += 1
        log(f"epoch {epoch + 1}/{args.epochs}: loss {total / n:.4f}, {time.time() - start:.0f} s")
        if after_epoch:
            after_epoch(model)
    return model, time.time() - start


def signed_distance(labels, cells):
    """Chessboard distance of each cell to the label's structure, negative inside it, capped at
    `cells` and scaled to [-1, 1]: repeated 3x3 dilations of the structure and of the open water."""
    inside = labels.float()[:, None]

    def distance(region):
        d, grown = torch.zeros_like(region), region
        for _ in range(cells):
            d = d + (1.0 - grown)
            grown = F.max_pool2d(grown, 3, stride=1, padding=1)
        return d

    return ((distance(inside) - distance(1.0 - inside)) / cells)[:, 0]


def export(model, path):
    model.eval()
    dummy = torch.zeros(1, 2, 128, 256)
    torch.onnx.export(
        model,
        dummy,
        path,
        opset_version=17,
        dynamo=False,
        input_names=["candidate_and_cfar"],
        output_names=["structure_softmax"],
        dynamic_axes={"candidate_and_cfar": {0: "batch"}, "structure_softmax": {0: "batch"}},
    )


def write_reference(onnx_path, inputs, out_dir):
    """What Python onnxruntime makes of the first validation samples: the Rust test's answer."""
    import onnxruntime

    session = onnxruntime.InferenceSession(onnx_path, providers=["CPUExecutionProvider"])
    x = inputs.astype(np.float32)
    y = session.run(None, {"candidate_and_cfar": x})[0]
    np.save(os.path.join(out_dir, "reference_inputs.npy"), inputs)
    np.save(os.path.join(out_dir, "reference_outputs.npy"), y.astype(np.float32))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train", nargs="+", required=True, help="dataset folders of `oislam dataset`")
    ap.add_argument("--val", required=True, help="validation dataset folder")
    ap.add_argument("--out", required=True)
    ap.add_argument("--name", default="oislam-unet")
    ap.add_argument("--quick", action="store_true", help="a tiny model in under 2 minutes (CI)")
    ap.add_argument("--base", type=int, default=8)
    ap.add_argument("--levels", type=int, default=4)
    ap.add_argument("--dropout", type=float, default=0.1)
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--speckle-sigma", type=float, default=0.3)
    ap.add_argument("--moved-weight", type=float, default=0.0, help="extra loss weight on cells where the label differs from the candidate")
    ap.add_argument("--boundary-weight", type=float, default=0.0, help="weight of the boundary loss (structure drawn off the label's, by its distance)")
    ap.add_argument("--boundary-cells", type=int, default=24, help="distance cap of the boundary loss, cells")
    ap.add_argument("--max-train", type=int, default=0, help="use at most this many training samples")
    ap.add_argument("--max-val", type=int, default=0, help="use at most this many validation samples")
    ap.add_argument("--ablation", action="store_true", help="also train without augmentation")
    ap.add_argument("--no-augmentation", action="store_true", help="train only without augmentation")
    ap.add_argument("--checkpoint", action="store_true", help="export the model after every epoch")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    if args.quick:
        args.base, args.levels, args.epochs = 4, 3, 1
        args.max_train = args.max_train or 96
        args.max_val = args.max_val or 16
    torch.set_num_threads(args.threads)
    os.makedirs(args.out, exist_ok=True)

    def log(msg):
        print(msg, flush=True)

    parts = [load(d) for d in args.train]
    train_inputs = np.concatenate([p[0] for p in parts])
    train_labels = np.concatenate([p[1] for p in parts])
    if args.max_train:
        pick = np.random.default_rng(args.seed).permutation(train_inputs.shape[0])[: args.max_train]
        train_inputs, train_labels = train_inputs[np.sort(pick)], train_labels[np.sort(pick)]
    val_inputs, val_labels, fan = load(args.val)
    if args.max_val:
        val_inputs, val_labels = val_inputs[: args.max_val], val_labels[: args.max_val]
    log(f"{train_inputs.shape[0]} training samples, {val_inputs.shape[0]} validation samples")

    metrics = {
        "settings": {k: v for k, v in vars(args).items() if k not in ("train", "val", "out")},
        "train": [os.path.basename(os.path.normpath(d)) for d in args.train],
        "val": os.path.basename(os.path.normpath(args.val)),
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, {args.threads} threads",
    }
    # The candidate image itself as the prediction: what the network has to beat.
    inside = fan.astype(bool)
    _, _, metrics["auc_candidate_as_is"] = roc(
        val_inputs[:, 0][:, inside].ravel().astype(np.float64), val_labels[:, inside].ravel()
    )
    curves = {}
    runs = [("plain", False)] if args.no_augmentation else [("augmented", True)]
    if args.ablation and not args.no_augmentation:
        runs.append(("plain", False))
    onnx_path = os.path.join(args.out, f"{args.name}.onnx")
    model = None
    for name, augmentation in runs:
        checkpoint = (lambda m: export(m, onnx_path)) if args.checkpoint and model is None else None
        m, seconds = train(args, train_inputs, train_labels, augmentation, lambda s, n=name: log(f"[{n}] {s}"), checkpoint)
        fpr, tpr, auc = evaluate(m, val_inputs, val_labels, fan)
        log(f"[{name}] validation AUC {auc:.4f} ({seconds:.0f} s of training)")
        metrics[f"auc_{name}"] = auc
        metrics[f"training_seconds_{name}"] = seconds
        curves[name] = (fpr, tpr, auc)
        if model is None:
            model = m
    metrics["parameters"] = sum(p.numel() for p in model.parameters())
    export(model, onnx_path)
    if args.quick:
        write_reference(onnx_path, val_inputs[:4], args.out)
    try:
        plot_roc([(name, *c) for name, c in curves.items()], f"synthetic overhead image, {metrics['val']}", os.path.join(args.out, f"{args.name}-roc.png"))
    except ImportError:
        log("matplotlib not installed: no ROC picture")
    with open(os.path.join(args.out, f"{args.name}-metrics.json"), "w") as f:
        json.dump(metrics, f, indent=2)
    log(f"wrote {onnx_path} and its metrics")


if __name__ == "__main__":
    main()
