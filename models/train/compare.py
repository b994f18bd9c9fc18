#!/usr/bin/env python3
"""Speed and accuracy of trained models side by side, for the model card's table: each ONNX
model's inference time in onnxruntime (one sample, 2 intra-op threads, as the Rust side runs
it), its validation AUC inside the fan, and its structure at the registration's threshold (IoU
with the label, share not in the label); with --int8 also each model quantised to int8 (static
QDQ, calibrated on training samples).

    python3 models/train/compare.py --val out/datasets/val-marina --calibration out/datasets/train-marina \
        --int8 out/train/base8/oislam-unet.onnx out/train/base4/oislam-unet.onnx
"""

import argparse
import json
import os
import time

import numpy as np
import onnxruntime as ort

from train import load, plot_roc, roc


def session(path, threads=2):
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    return ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])


def timing_ms(s, x, runs=200):
    for _ in range(10):
        s.run(None, {"candidate_and_cfar": x})
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        s.run(None, {"candidate_and_cfar": x})
        times.append(time.perf_counter() - t)
    return 1e3 * float(np.median(times))


def curve(s, inputs, labels, fan, threshold):
    """ROC inside the fan, and the structure as the registration takes it (p >= threshold):
    its IoU with the label and the share of it that the label does not hold (structure drawn
    where there is none, which fails the registration's overlap gate)."""
    p = np.concatenate(
        [s.run(None, {"candidate_and_cfar": inputs[i : i + 32].astype(np.float32)})[0][:, 1] for i in range(0, len(inputs), 32)]
    )
    inside = fan.astype(bool)
    drawn, label = (p >= threshold)[:, inside], labels[:, inside].astype(bool)
    iou = (drawn & label).sum() / max((drawn | label).sum(), 1)
    not_there = (drawn & ~label).sum() / max(drawn.sum(), 1)
    return (*roc(p[:, inside].ravel(), labels[:, inside].ravel()), float(iou), float(not_there))


def quantise(path, calibration):
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.items = iter(calibration[i : i + 1].astype(np.float32) for i in range(len(calibration)))

        def get_next(self):
            x = next(self.items, None)
            return None if x is None else {"candidate_and_cfar": x}

    pre = path.replace(".onnx", "-pre.onnx")
    out = path.replace(".onnx", "-int8.onnx")
    quant_pre_process(path, pre)
    quantize_static(pre, out, Reader(), quant_format=QuantFormat.QDQ, activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8)
    os.remove(pre)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("models", nargs="+")
    ap.add_argument("--val", required=True)
    ap.add_argument("--calibration", help="dataset whose first 64 samples calibrate int8")
    ap.add_argument("--int8", action="store_true")
    ap.add_argument("--max-val", type=int, default=500)
    ap.add_argument("--threshold", type=float, default=0.7, help="structure probability the registration takes as structure")
    ap.add_argument("--json")
    ap.add_argument("--roc", help="PNG of the ROC curves (fp32 models, with the candidate image as it is)")
    ap.add_argument("--labels", nargs="*", help="names of the models in the ROC legend")
    a = ap.parse_args()
    inputs, labels, fan = load(a.val)
    inputs, labels = inputs[: a.max_val], labels[: a.max_val]
    calibration = load(a.calibration)[0][:64] if a.calibration else inputs[:64]
    rows = []
    curves = []
    for k, path in enumerate(a.models):
        variants = [("fp32", path)]
        if a.int8:
            variants.append(("int8", quantise(path, calibration)))
        for precision, p in variants:
            s = session(p)
            fpr, tpr, area, iou, not_there = curve(s, inputs, labels, fan, a.threshold)
            if precision == "fp32":
                curves.append((a.labels[k] if a.labels else os.path.basename(p), fpr, tpr, area))
            row = {
                "model": os.path.relpath(p),
                "precision": precision,
                "ms": timing_ms(s, inputs[:1].astype(np.float32)),
                "auc": area,
                "iou": iou,
                "drawn_not_in_label": not_there,
                "bytes": os.path.getsize(p),
            }
            rows.append(row)
            print(
                f"{row['model']:<48} {precision:<5} {row['ms']:6.2f} ms  AUC {area:.4f}  IoU {iou:.3f}  "
                f"not in the label {100 * not_there:.1f} %  {row['bytes'] / 1e3:.0f} kB",
                flush=True,
            )
    if a.roc:
        inside = fan.astype(bool)
        fpr, tpr, area = roc(inputs[:, 0][:, inside].ravel().astype(np.float64), labels[:, inside].ravel())
        curves.append(("candidate image as it is", fpr, tpr, area))
        plot_roc(curves, f"synthetic overhead image, {os.path.basename(os.path.normpath(a.val))}, inside the fan", a.roc)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
