//! End to end over loopback: the real `oislam-hil serve` (emulated ArduSub and M750d, the
//! simulated `fly-through-lr` at 4x) and the real `oislam run`, with a fault of every kind. The
//! companion must keep estimates at >= 10 Hz, answer each ping within 50 ms (median), pass
//! EKF3's checks, and recover from every fault within 2 s of its end without a restart.

mod common;

use common::{Reaper, hil_binary, spawn_companion, wait_for_file};
use std::net::UdpSocket;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const FAULTS: &str = r#"
[[fault]]
at_s = 20
kind = "sonar_tcp_reset"
[[fault]]
at_s = 30
kind = "sonar_silent"
duration_s = 14
[[fault]]
at_s = 50
kind = "sonar_overheat"
duration_s = 8
[[fault]]
at_s = 62
kind = "mavlink_loss"
duration_s = 8
[[fault]]
at_s = 74
kind = "mavlink_duplicate"
duration_s = 6
[[fault]]
at_s = 84
kind = "mavlink_reorder"
duration_s = 6
[[fault]]
at_s = 94
kind = "mavlink_corrupt"
duration_s = 6
[[fault]]
at_s = 104
kind = "link_outage"
duration_s = 6
[[fault]]
at_s = 116
kind = "dvl_dropout"
duration_s = 8
"#;

/// One HIL run at a time: two would share the two cores and each other's timing.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Runs the real `oislam-hil serve` with `serve_args` (after the sonar ports and the files it
/// writes) and the real `oislam run` on the configuration it writes, edited by `edit`; returns
/// the HIL's report and the estimates EKF3 took (its CSV). Each run gets its own directory
/// `name`.
fn hil_run(
    hil: &Path,
    name: &str,
    serve_args: &[String],
    edit: impl FnOnce(String) -> String,
    limit: Duration,
) -> (serde_json::Value, String) {
    let dir = common::scratch_dir(&format!("e2e-{name}"));
    std::fs::write(dir.join("faults.toml"), FAULTS).unwrap();
    let status_port = UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let server = Command::new(hil)
        .current_dir(&dir)
        .args(["serve", "--sonar-tcp", "127.0.0.1:0", "--sonar-status-to", &format!("127.0.0.1:{status_port}")])
        .args(["--companion-config", "companion.toml", "--report", "report.json"])
        .args(serve_args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut server = Reaper(server);
    wait_for_file(&dir.join("companion.toml"), "oislam-hil serve");
    let config = edit(std::fs::read_to_string(dir.join("companion.toml")).unwrap());
    std::fs::write(dir.join("companion.toml"), config).unwrap();
    let companion = spawn_companion(&dir);
    let deadline = Instant::now() + limit;
    let status = loop {
        if let Some(s) = server.0.try_wait().unwrap() {
            break s;
        }
        assert!(Instant::now() < deadline, "the HIL run did not end");
        std::thread::sleep(Duration::from_millis(200));
    };
    assert!(status.success());
    drop(companion);
    let r = serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap();
    let estimates = std::fs::read_to_string(dir.join("report.estimates.csv")).unwrap();
    std::fs::remove_dir_all(&dir).ok();
    (r, estimates)
}

fn args(a: &[&str]) -> Vec<String> {
    a.iter().map(|s| s.to_string()).collect()
}

#[test]
fn companion_keeps_rate_latency_and_recovers_from_every_fault() {
    let Some(hil) = hil_binary() else { return };
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let serve = args(&["--speed", "4", "--duration", "135", "--mavlink-tcp", "127.0.0.1:0", "--faults", "faults.toml"]);
    let (r, _) = hil_run(&hil, "faults", &serve, |c| c, Duration::from_secs(150));
    eprintln!("{}", serde_json::to_string_pretty(&r).unwrap());
    let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
    assert!(f("estimate_rate_hz") >= 10.0, "rate {}", f("estimate_rate_hz"));
    assert!(r["latency_after_ping_ms"]["p50"].as_f64().unwrap() <= 50.0, "{}", r["latency_after_ping_ms"]);
    let ekf = &r["ekf"];
    for k in ["rejected_non_finite", "rejected_frames", "rejected_time_not_increasing", "rejected_sender"] {
        assert_eq!(ekf[k], 0, "EKF3 would reject: {k}");
    }
    assert_eq!(ekf["companion_identity"], serde_json::json!([1, 197, "MAV_TYPE_ONBOARD_CONTROLLER"]));
    assert_eq!(ekf["origin_sets"], 1);
    let texts: Vec<&str> = ekf["status_texts"].as_array().unwrap().iter().map(|t| t[1].as_str().unwrap()).collect();
    assert!(texts.iter().any(|t| t.contains("sonar overheating")), "{texts:?}");
    for fault in r["faults"].as_array().unwrap() {
        let after = fault["recovered_after_s"].as_f64();
        assert!(after.is_some_and(|s| s <= 2.0), "fault {} recovered after {after:?} s", fault["fault"]);
    }
    // The baseline (no overhead factors) with a DVL dropout, a link outage and lost DVL frames
    // in the run. At 4x a dropout bridged by elapsed time is bridged at a quarter of the
    // distance (DVL intervals are mission time, arrivals wall time), so the accuracy over those
    // faults is judged at 1x (docs/results.md); here the bound only catches a runtime that loses
    // its way.
    assert!(f("position_mae_m") <= 3.0, "MAE {} m", f("position_mae_m"));
}

#[test]
fn the_blueos_way_udp_from_the_router_to_the_companion() {
    let Some(hil) = hil_binary() else { return };
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let companion_port = UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let to = format!("127.0.0.1:{companion_port}");
    let serve = args(&["--speed", "4", "--duration", "60", "--mavlink-tcp", "127.0.0.1:0", "--mavlink-udp-to", &to]);
    // The companion listens where the router sends, as on a BlueOS vehicle.
    let udpin = |config: String| {
        config
            .lines()
            .map(|l| if l.starts_with("connection") { format!("connection = \"udpin:{to}\"") } else { l.to_string() })
            .collect::<Vec<_>>()
            .join("\n")
    };
    let (r, _) = hil_run(&hil, "udp", &serve, udpin, Duration::from_secs(60));
    assert!(r["estimate_rate_hz"].as_f64().unwrap() >= 10.0, "{r}");
    assert!(r["latency_after_ping_ms"]["p50"].as_f64().unwrap() <= 50.0, "{r}");
    assert_eq!(r["mavlink_connections"], 0, "the run went over UDP");
    for k in ["rejected_non_finite", "rejected_frames", "rejected_time_not_increasing", "rejected_sender"] {
        assert_eq!(r["ekf"][k], 0, "EKF3 would reject: {k}");
    }
    assert!(r["position_mae_m"].as_f64().unwrap() <= 1.5, "{r}");
    // DESIGN.md's fly-through targets, in the paper's metric (relative to the first estimate),
    // on this first minute of the mission.
    let rel = &r["relative_to_first"];
    eprintln!("relative to the first estimate: {rel}");
    assert!(rel["position_mae_m"].as_f64().unwrap() <= 0.5, "{rel}");
    assert!(rel["yaw_mae_deg"].as_f64().unwrap() <= 1.5, "{rel}");
}

/// The estimate is absolute in the map: when an overhead-image factor moves it by more than
/// `reset_distance_m`, EKF3 must be told (`reset_counter` + 1) or it takes the step for motion.
/// The initial fix is put 2.5 m north of the truth (its prior widened to admit that, to 2 m: a
/// fix still trusted as it is, `[slam.localisation] trust_fix_m`; a looser one is localised in
/// the map before any estimate goes out, so nothing jumps), so the first accepted factors pull
/// the estimate back by more than the 1 m reset distance.
#[test]
fn an_overhead_factor_that_moves_the_estimate_goes_out_with_a_reset() {
    let Some(hil) = hil_binary() else { return };
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // The first factors are accepted near 165 s of fly-through-lr, where the route meets piers.
    let serve = args(&["--speed", "4", "--duration", "220", "--mavlink-tcp", "127.0.0.1:0"]);
    let shifted = |config: String| {
        config
            .lines()
            .map(|l| match l.split_once(" = ") {
                Some(("initial_north_m", v)) => format!("initial_north_m = {}", v.parse::<f64>().unwrap() + 2.5),
                Some(("initial_sigma_m", _)) => "initial_sigma_m = 2.0".to_string(),
                _ => l.to_string(),
            })
            .collect::<Vec<_>>()
            .join("\n")
    };
    let (r, csv) = hil_run(&hil, "reset", &serve, shifted, Duration::from_secs(120));
    for k in ["rejected_non_finite", "rejected_frames", "rejected_time_not_increasing", "rejected_sender"] {
        assert_eq!(r["ekf"][k], 0, "EKF3 would reject: {k}");
    }
    // wall_s,sim_s,north,east,yaw,true_north,true_east,true_yaw,sigma_m,reset_counter
    let rows: Vec<Vec<f64>> =
        csv.lines().skip(1).map(|l| l.split(',').map(|v| v.parse().unwrap_or(f64::NAN)).collect()).collect();
    assert!(rows.len() > 200, "{} estimates", rows.len());
    let mut jumps = 0;
    for w in rows.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        let moved = (b[2] - a[2]).hypot(b[3] - a[3]);
        let truly = (b[5] - a[5]).hypot(b[6] - a[6]);
        if moved - truly > 1.0 {
            jumps += 1;
            assert_ne!(a[9], b[9], "a {:.2} m step at {:.1} s went out without a reset", moved - truly, b[1]);
        }
    }
    let resets = r["ekf"]["resets"].as_u64().unwrap();
    assert!(resets >= 1, "no reset: the factors never moved the estimate by 1 m ({jumps} steps)");
    // The factors took the fix error out: once the last reset is out, the error is less than
    // half of what it was in the ten seconds before the first. (How many resets it takes
    // depends on which pings a loaded machine keeps at four times real time.)
    let error =
        |rows: &[Vec<f64>]| rows.iter().map(|e| (e[2] - e[5]).hypot(e[3] - e[6])).sum::<f64>() / rows.len() as f64;
    let first = rows.iter().position(|e| e[9] != rows[0][9]).unwrap();
    let last = rows.iter().position(|e| e[9] == rows[rows.len() - 1][9]).unwrap();
    let (t_first, t_last) = (rows[first][1], rows[last][1]);
    let before: Vec<Vec<f64>> = rows[..first].iter().filter(|e| e[1] >= t_first - 10.0).cloned().collect();
    let (before, after) = (error(&before), error(&rows[last..]));
    eprintln!(
        "{resets} resets, {jumps} steps over 1 m; first reset at {t_first:.1} s, last at {t_last:.1} s: \
         error {before:.2} m before the first, {after:.2} m after the last"
    );
    assert!(after < 0.5 * before, "error {before:.2} m before the first reset, {after:.2} m after the last");
}
