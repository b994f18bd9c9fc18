#!/usr/bin/env bash
# Whole-route closed-loop runs against ArduSub SITL by the steps of hil/sitl/README.md, one after
# another, and a line per run from the follower's report:
#
#   hil/sitl/whole_route.sh RUNS [WORKDIR]
#
# ARDUSUB_SITL: the SITL binary (default ../shared/sitl/ardusub); OISLAM_BIN: where oislam and
# oislam-hil are (default target/release).
#
# Each run: SITL at the trajectory's home with the project's 4.7 extnav parameters and
# sitl-extra.params, `oislam run` on SERIAL0 with the configuration `oislam-hil sitl-home` writes,
# the follower on SERIAL1 flying fly-through-lr for up to 600 s. Needs the release binaries
# (cargo build --release --workspace).
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
runs="${1:-5}"
work="${2:-$root/out/sitl-whole-route}"
sitl="${ARDUSUB_SITL:-$root/../shared/sitl/ardusub}"
bin="${OISLAM_BIN:-$root/target/release}"
[ -x "$sitl" ] || { echo "no ArduSub SITL at $sitl (set ARDUSUB_SITL)" >&2; exit 1; }
mkdir -p "$work"
for n in $(seq 1 "$runs"); do
  dir="$work/run-$n"
  rm -rf "$dir" && mkdir -p "$dir" && cd "$dir"
  home=$("$bin/oislam-hil" sitl-home --world val-marina --trajectory fly-through-lr --companion-config sitl-companion.toml)
  "$sitl" --model vectored --speedup 1 --home "$home" \
    --defaults "$root/firmware-params/ardusub-4.7-extnav.params,$root/hil/sitl/sitl-extra.params" -I0 \
    >sitl.log 2>&1 &
  sitl_pid=$!
  sleep 2
  "$bin/oislam" run --config sitl-companion.toml --out out >companion.log 2>&1 &
  companion_pid=$!
  sleep 2
  "$bin/oislam-hil" sonar --world val-marina --trajectory fly-through-lr \
    --tcp 127.0.0.1:52100 --status-to 127.0.0.1:52102 \
    --follow 127.0.0.1:5762 --drive --duration 600 --report follow.json >follow.log 2>&1 || true
  kill -INT "$companion_pid" 2>/dev/null || true
  wait "$companion_pid" 2>/dev/null || true
  kill "$sitl_pid" 2>/dev/null || true
  wait "$sitl_pid" 2>/dev/null || true
  python3 - "$n" follow.json <<'EOF'
import json, sys
r = json.load(open(sys.argv[2]))
print(f"run {sys.argv[1]}: {r['ended']}; cross-track {r['cross_track_mean_m']:.2f} m (max {r['cross_track_max_m']:.2f}); "
      f"EKF3 {r['ekf_error_mean_m']:.2f} m, oislam {r['estimate_error_mean_m']:.2f} m from the truth; "
      f"first yaw {r['first_estimate_yaw_error_deg'] or float('nan'):+.2f} deg, first 60 s at most {r['early_yaw_error_max_deg']:.2f} deg; "
      f"{100 * r['consistent_share']:.2f} % of {r['estimates_with_covariance']} within 3 sigma; failures {r['failures']}")
EOF
done
