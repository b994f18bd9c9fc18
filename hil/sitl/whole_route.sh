#!/usr/bin/env bash
# Whole-route closed-loop runs against ArduSub SITL by the steps of hil/sitl/README.md, one after
# another, and a line per run from the follower's report:
#
#   hil/sitl/whole_route.sh RUNS [WORKDIR] [INSTANCE]
#
# ARDUSUB_SITL: the SITL binary (default ../shared/sitl/ardusub); OISLAM_BIN: where oislam and
# oislam-hil are (default target/release). INSTANCE (default 0) is SITL's -I: its ports are
# 5760 + 10 INSTANCE and up, the emulated sonar's 52100 + 10 INSTANCE (data) and + 2 (status),
# so that two sets of runs can go side by side (each needs little of the machine).
#
# Each run: SITL at the trajectory's home with the project's 4.7 extnav parameters and
# sitl-extra.params, `oislam run` on SERIAL0 with the configuration `oislam-hil sitl-home` writes,
# the follower on SERIAL1 flying fly-through-lr for up to 600 s. Needs the release binaries
# (cargo build --release --workspace).
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
runs="${1:-5}"
work="${2:-$root/out/sitl-whole-route}"
instance="${3:-0}"
sitl="${ARDUSUB_SITL:-$root/../shared/sitl/ardusub}"
bin="${OISLAM_BIN:-$root/target/release}"
[ -x "$sitl" ] || { echo "no ArduSub SITL at $sitl (set ARDUSUB_SITL)" >&2; exit 1; }
serial0=$((5760 + 10 * instance)); serial1=$((5762 + 10 * instance))
data=$((52100 + 10 * instance)); status=$((52102 + 10 * instance)); http=$((8095 + instance))
mkdir -p "$work"
for n in $(seq 1 "$runs"); do
  dir="$work/run-$n"
  rm -rf "$dir" && mkdir -p "$dir" && cd "$dir"
  home=$("$bin/oislam-hil" sitl-home --world val-marina --trajectory fly-through-lr --companion-config written.toml)
  sed -e "s/127.0.0.1:5760/127.0.0.1:$serial0/" -e "s/data_port = 52100/data_port = $data/" \
      -e "s/status_port = 52102/status_port = $status/" written.toml > sitl-companion.toml
  printf '\n[http]\nlisten = "127.0.0.1:%s"\n' "$http" >> sitl-companion.toml
  "$sitl" --model vectored --speedup 1 --home "$home" \
    --defaults "$root/firmware-params/ardusub-4.7-extnav.params,$root/hil/sitl/sitl-extra.params" -I"$instance" \
    >sitl.log 2>&1 &
  sitl_pid=$!
  sleep 2
  "$bin/oislam" run --config sitl-companion.toml --out out >companion.log 2>&1 &
  companion_pid=$!
  sleep 2
  "$bin/oislam-hil" sonar --world val-marina --trajectory fly-through-lr \
    --tcp "127.0.0.1:$data" --status-to "127.0.0.1:$status" \
    --follow "127.0.0.1:$serial1" --drive --duration 600 --report follow.json >follow.log 2>&1 || true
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
