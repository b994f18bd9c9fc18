#!/usr/bin/env bash
# Assembles the BlueOS extension's root directory: what the image's last stage copies to `/`
# and nothing else (the Dockerfile's base is debian:bookworm-slim, for glibc).
#
#   blueos/rootfs.sh TARGET BINARY OUT
#
# TARGET is the Rust target the BINARY was built for (x86_64-unknown-linux-gnu,
# aarch64-unknown-linux-gnu, armv7-unknown-linux-gnueabihf). OUT/opt/oislam gets:
#   bin/oislam, bin/start               the binary and the container's entry point
#   bin/libonnxruntime.so.*             ONNX Runtime from the onnxruntime wheel for the target
#                                       (none for 32-bit ARM: oislam then registers directly)
# These are where the binary looks: the library beside it, the model and the page up from it.
#   models/oislam-unet.onnx             the shipped network
#   share/oislam/web/                   the pilot's page, with Leaflet from web/node_modules
#   share/oislam/companion.toml         the configuration a first start copies into the bind
set -euo pipefail
[ $# -eq 3 ] || { sed -n '2,14p' "$0" >&2; exit 2; }
target=$1 binary=$2 out=$3
here="$(cd "$(dirname "$0")/.." && pwd)"
ort_version=1.31.1
root="$out/opt/oislam"
rm -rf "$out"
mkdir -p "$root/bin" "$root/models" "$root/share/oislam/web/node_modules/leaflet/dist"
install -m 755 "$binary" "$root/bin/oislam"
install -m 755 "$here/blueos/start" "$root/bin/start"
install -m 644 "$here/models/oislam-unet.onnx" "$root/models/"
install -m 644 "$here/blueos/companion.toml" "$root/share/oislam/companion.toml"
for f in index.html app.js style.css; do install -m 644 "$here/web/$f" "$root/share/oislam/web/"; done
leaflet="$here/web/node_modules/leaflet/dist"
[ -f "$leaflet/leaflet.js" ] || (cd "$here/web" && npm ci --omit=dev --no-audit --no-fund --silent)
install -m 644 "$leaflet/leaflet.js" "$leaflet/leaflet.css" "$root/share/oislam/web/node_modules/leaflet/dist/"

# The library from the wheel PyPI ships for the target's platform (or ONNXRUNTIME_LIB, a
# libonnxruntime.so already at hand for it).
case "$target" in
  x86_64-*) platform=manylinux_2_28_x86_64 ;;
  aarch64-*) platform=manylinux_2_28_aarch64 ;;
  *) platform= ;;
esac
if [ -n "$platform" ] && [ -n "${ONNXRUNTIME_LIB:-}" ]; then
  install -m 644 "$ONNXRUNTIME_LIB" "$root/bin/"
elif [ -n "$platform" ]; then
  wheels="$(mktemp -d)"
  trap 'rm -rf "$wheels"' EXIT
  python3 -m pip download --quiet --disable-pip-version-check --no-deps --only-binary=:all: \
    --platform "$platform" --python-version 3.11 "onnxruntime==$ort_version" -d "$wheels"
  python3 - "$wheels" "$root/bin" <<'PY'
import glob, sys, zipfile
wheel = glob.glob(sys.argv[1] + "/onnxruntime-*.whl")[0]
with zipfile.ZipFile(wheel) as z:
    for name in z.namelist():
        if name.startswith("onnxruntime/capi/libonnxruntime.so"):
            open(sys.argv[2] + "/" + name.rsplit("/", 1)[1], "wb").write(z.read(name))
PY
else
  echo "no ONNX Runtime for $target: the image registers the sonar points directly"
fi
echo "assembled $root for $target"
