#!/usr/bin/env bash
# Every picture in README.md and docs/ from the current code: bash docs/img/make.sh
#   overlay-fly-through-lr.png/.svg   oislam demo's overlay of fly-through-lr
#   error-fly-through-lr.png          oislam demo's error against time of the same run
#   laps-long-distance.png            oislam demo --long's lap table as a plot
#   val-marina.png                    oislam world show, with the route
#   ping-polar.png, ping-fan.png      oislam ping, one ping of the demo's recording
#   web-view.png                      tests/web_view.rs's screenshot of the page (needs chromium)
#   unet-roc.png                      models/train/compare.py over the two trained models, when
#                                     out/train/ holds them (models/README.md, "Reproduce")
set -euo pipefail
cd "$(dirname "$0")/../.."
img=docs/img
out=out/pictures
cargo build --release --locked --bin oislam
oislam=./target/release/oislam
$oislam demo --out "$out/demo"
cp "$out/demo/fly-through-lr/overlay.png" "$img/overlay-fly-through-lr.png"
cp "$out/demo/fly-through-lr/overlay.svg" "$img/overlay-fly-through-lr.svg"
cp "$out/demo/fly-through-lr/error.png" "$img/error-fly-through-lr.png"
$oislam demo --long --out "$out/demo-long"
cp "$out/demo-long/long-distance/laps.png" "$img/laps-long-distance.png"
$oislam world show val-marina --trajectory fly-through-lr --out "$img/val-marina.png"
$oislam ping "$out/demo/fly-through-lr/mission.oisrec" --index 700 --out "$img/ping"
OISLAM_SCREENSHOT="$PWD/$img/web-view.png" cargo test --release --locked --test web_view
if [ -f out/train/base8/oislam-unet.onnx ] && [ -f out/train/base8-plain/oislam-unet.onnx ]; then
  python3 models/train/compare.py out/train/base8/oislam-unet.onnx out/train/base8-plain/oislam-unet.onnx \
    --val out/datasets/val-marina --calibration out/datasets/train-marina --int8 --roc "$img/unet-roc.png"
else
  echo "unet-roc.png left as it is: it needs the two trained models of models/README.md, Reproduce"
fi
git status --short "$img"
