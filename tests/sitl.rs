//! oislam against ArduPilot's own ArduSub SITL (hil/sitl/README.md): SITL is the vehicle and the
//! EKF, `oislam-hil sonar --follow --drive` the sonar, the DVL and the pilot, `oislam run` the
//! companion. Uses `ARDUSUB_SITL` when set, else `../shared/sitl/ardusub` beside the checkout;
//! says SKIPPED only when neither exists. Each run has its own working directory and port
//! offset (`-I`), so it can run beside other tests.

mod common;

use common::Reaper;
use std::net::{TcpListener, UdpSocket};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Duration;

fn sitl_binary() -> Option<PathBuf> {
    let shared = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/sitl/ardusub");
    let p = std::env::var_os("ARDUSUB_SITL").map(PathBuf::from).unwrap_or(shared);
    if p.exists() {
        Some(p)
    } else {
        eprintln!("SKIPPED: no ArduSub SITL ({} absent; set ARDUSUB_SITL to one)", p.display());
        None
    }
}

/// An instance number whose four TCP ports (5760 + 10 N ..= 5763 + 10 N) are free now.
fn free_instance() -> u16 {
    (10..60)
        .find(|n| (0..4).all(|k| TcpListener::bind(("127.0.0.1", 5760 + 10 * n + k)).is_ok()))
        .expect("no free SITL instance")
}

fn free_tcp_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// Waits (up to 20 s) until something listens on `port`: binding it then fails.
fn wait_until_listening(port: u16) {
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    while TcpListener::bind(("127.0.0.1", port)).is_ok() {
        assert!(std::time::Instant::now() < deadline, "SITL did not open port {port}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// One start at a time: each run looks for a free instance number, and two looking at once
/// could pick the same one. Once its SITL holds SERIAL0, the next may look.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Who sends EKF3 its external navigation.
#[derive(Clone, Copy, PartialEq)]
enum Estimates {
    Oislam,
    /// The follower, from SITL's own true pose: the reference run.
    Truth,
}

/// What the companion is told of the start.
#[derive(Clone, Copy, PartialEq)]
enum Start {
    /// The fix `sitl-home` writes: the route's start, sigma 1 m / 1 deg.
    Fix,
    /// That fix moved `off_m` north and stated with sigma `off_m`, the heading left to the
    /// compass: not trusted, so the companion localises in the map first, and the follower flies
    /// by hand until EKF3 takes estimates.
    Loose { off_m: f64 },
}

/// SITL (with `extra` parameter lines after the project's), `oislam run` (or the truth) and
/// the follower for `seconds` (`drive`: flying the route); the follower's report.
fn closed_loop(
    sitl: &std::path::Path,
    name: &str,
    extra: &str,
    drive: bool,
    seconds: u32,
    estimates: Estimates,
    start: Start,
) -> serde_json::Value {
    let hil = PathBuf::from(env!("CARGO_BIN_EXE_oislam")).with_file_name("oislam-hil");
    assert!(hil.exists(), "{} not built (cargo test --workspace)", hil.display());
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let dir = common::scratch_dir(&format!("sitl-{name}"));
    let home = Command::new(&hil)
        .args(["sitl-home", "--world", "val-marina", "--trajectory", "fly-through-lr", "--companion-config"])
        .arg(dir.join("companion.toml"))
        .output()
        .unwrap();
    assert!(home.status.success());
    let home = String::from_utf8(home.stdout).unwrap().trim().to_string();
    let starting = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let instance = free_instance();
    let (serial0, serial1) = (5760 + 10 * instance, 5762 + 10 * instance);
    let (data, status) = (free_tcp_port(), free_udp_port());
    let config = std::fs::read_to_string(dir.join("companion.toml"))
        .unwrap()
        .replace("tcpout:127.0.0.1:5760", &format!("tcpout:127.0.0.1:{serial0}"))
        .replace("data_port = 52100", &format!("data_port = {data}"))
        .replace("status_port = 52102", &format!("status_port = {status}"))
        // The direct registration: before the declination was set, SITL's heading sat 7-18 deg
        // off SIM_STATE's, and the network's more numerous factors turned oislam's track to the
        // true heading harder, away from EKF3's (8 and 10 m off the route in two runs of two).
        // With the declination set, this test with the network was 3.46 and 3.44 m off the
        // route (EKF3 6.3 and 5.8 m from the truth), against 1.64 m with these.
        + "\n[slam.overhead]\nregistration = \"direct\"\n";
    let config = match start {
        Start::Fix => config,
        Start::Loose { off_m } => config
            .lines()
            .filter(|l| !l.starts_with("initial_heading_deg"))
            .map(|l| match l.split_once(" = ") {
                Some(("initial_north_m", v)) => format!("initial_north_m = {}", v.parse::<f64>().unwrap() + off_m),
                Some(("initial_sigma_m", _)) => format!("initial_sigma_m = {off_m}"),
                _ => l.to_string(),
            })
            .collect::<Vec<_>>()
            .join("\n"),
    };
    std::fs::write(dir.join("companion.toml"), config).unwrap();
    std::fs::write(dir.join("extra.params"), extra).unwrap();
    let defaults = format!(
        "{},{},{}",
        root.join("firmware-params/ardusub-4.7-extnav.params").display(),
        root.join("hil/sitl/sitl-extra.params").display(),
        dir.join("extra.params").display()
    );
    let _sitl = Reaper(
        Command::new(sitl)
            .current_dir(&dir)
            .args(["--model", "vectored", "--speedup", "1", "--home", &home, "--defaults", &defaults])
            .arg(format!("-I{instance}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    wait_until_listening(serial0);
    drop(starting);
    let _companion = (estimates == Estimates::Oislam).then(|| {
        Reaper(
            Command::new(env!("CARGO_BIN_EXE_oislam"))
                .current_dir(&dir)
                .args(["run", "--config", "companion.toml", "--out", "out"])
                .stderr(Stdio::null())
                .spawn()
                .unwrap(),
        )
    });
    std::thread::sleep(Duration::from_secs(2));
    let mut follow = Command::new(&hil);
    follow
        .current_dir(&dir)
        .args(["sonar", "--world", "val-marina", "--trajectory", "fly-through-lr"])
        .args(["--tcp", &format!("127.0.0.1:{data}"), "--status-to", &format!("127.0.0.1:{status}")])
        // SITL waits for a client on SERIAL0 before it opens the others: without the companion
        // the follower is that client.
        .args(["--follow", &format!("127.0.0.1:{}", if estimates == Estimates::Oislam { serial1 } else { serial0 })])
        .args(["--duration", &seconds.to_string()])
        .args(["--report", "follow.json"]);
    if drive {
        follow.arg("--drive");
    }
    if let Start::Loose { .. } = start {
        follow.arg("--by-hand-until-nav");
    }
    if estimates == Estimates::Truth {
        follow.arg("--feed-truth");
    }
    let follow = follow.output().unwrap();
    assert!(follow.status.success(), "{}", String::from_utf8_lossy(&follow.stderr));
    eprintln!("{}", String::from_utf8_lossy(&follow.stdout));
    let r = serde_json::from_str(&std::fs::read_to_string(dir.join("follow.json")).unwrap()).unwrap();
    std::fs::remove_dir_all(&dir).ok();
    r
}

fn texts(r: &serde_json::Value) -> Vec<String> {
    r["status_texts"].as_array().unwrap().iter().filter_map(|t| t.as_str().map(String::from)).collect()
}

#[test]
fn ardusub_sitl_flies_the_route_on_oislam() {
    let Some(sitl) = sitl_binary() else { return };
    // Side by side: each SITL runs in real time and needs little of the machine.
    let (reference, r) = std::thread::scope(|s| {
        let reference = s.spawn(|| closed_loop(&sitl, "reference", "", true, 100, Estimates::Truth, Start::Fix));
        let r = closed_loop(&sitl, "fly", "", true, 100, Estimates::Oislam, Start::Fix);
        (reference.join().unwrap(), r)
    });
    let texts = texts(&r);
    assert!(texts.iter().any(|t| t.contains("using external nav")), "EKF3 never took the estimates: {texts:?}");
    assert!(r["sim_states"].as_u64().unwrap() > 1000, "SIM_STATE did not flow");
    // The site's declination is set (`hil/sitl/sitl-extra.params`), so the preflight check is quiet.
    assert!(!texts.iter().any(|t| t.starts_with("oislam: COMPASS_DEC")), "{texts:?}");
    // The pilot flies it: armed in GUIDED only after EKF3 took the estimates, along the route at
    // the carrot's pace, at depth. `FollowReport::failures` (whose unit test shows that a vehicle
    // that never armed, or crept, fails it) holds the full bar: 90 % of the planned distance at
    // 80 % of the planned speed, a cross-track mean of 1 m and depth within 0.3 m. With the
    // heading from the gyro held to the magnetometer and the DVL's vertical velocity, seven runs
    // were 0.27-0.45 m off the route. Before the DVL reported its vertical velocity, one run in
    // five (and one in CI) went 2.5-3.6 m off: the DVL said it did not sink while it dived, EKF3's
    // lane held that height, the vehicle went on down to 12 m, out of the DVL's range.
    let (ekf, armed) = (r["ekf_external_nav_s"].as_f64(), r["armed_s"].as_f64());
    assert!(ekf.zip(armed).is_some_and(|(e, a)| e <= a), "never armed after EKF3 took the estimates: {r:#}");
    assert_eq!(r["failures"].as_array().map(Vec::len), Some(0), "not flown as planned: {r:#}");
    // The first estimate's heading is SITL's (within 2 deg), and what every estimate states covers
    // its error (99 % within 3 sigmas in north, east and yaw): both in `failures` too, spelt out
    // here. Before the heading waited for the magnetometer to settle, the first estimate was
    // 47 deg off while stating 0.9 deg (shared/data/sitl-runs/heading-at-start).
    let first = r["first_estimate_yaw_error_deg"].as_f64();
    assert!(first.is_some_and(|e| e.abs() <= 2.0), "first estimate's yaw {first:?} deg off: {r:#}");
    let (consistent, stated) = (r["consistent_share"].as_f64().unwrap(), r["estimates_with_covariance"].as_u64());
    eprintln!(
        "first yaw {:+.2} deg, at most {:.2} deg in the first 60 s; {:.2} % of {stated:?} within 3 sigma",
        first.unwrap_or(f64::NAN),
        r["early_yaw_error_max_deg"].as_f64().unwrap_or(f64::NAN),
        100.0 * consistent
    );
    assert!(stated.is_some_and(|n| n > 500) && consistent >= 0.99, "stated sigmas do not cover the errors: {r:#}");
    // The reference run flies on SITL's own pose: it must fly too, and EKF3's lane switches in
    // it are SITL's. oislam's run may add at most one (it had 1 and 0 against 0 and 0).
    assert!(reference["armed_s"].as_f64().is_some(), "the reference run never armed: {reference:#}");
    let lanes = |v: &serde_json::Value| v["ekf_lane_switches"].as_u64().unwrap();
    eprintln!("lane switches: {} (the reference run on SITL's truth: {})", lanes(&r), lanes(&reference));
    assert!(lanes(&r) <= lanes(&reference) + 1, "EKF3 switched lanes more than on the truth: {r:#}");
}

/// Without a good fix: the start 10 m off and stated so, the heading the compass's. The companion
/// sends nothing until the sonar has localised it in the map, so EKF3 has no position; the pilot
/// flies the route by hand (ALT_HOLD) meanwhile, as on a dive without GPS. Once EKF3 takes the
/// estimates, GUIDED flies on from where the vehicle is, within the same bar as the run from the
/// paper's fix.
///
/// It passed in 2 of 4 runs while the compass heading was a plain factor: where no
/// registration gave a factor, the heading drifted 3-6.5 deg with SITL's magnetometer, the
/// estimate 2-5.6 m, 59-67 % within their 3 sigma. With the compass's slow error a bias in the
/// graph (`sitl-home`'s `[slam.noise]`), the failing run's recording replayed 0.27 m off with
/// 99.8 % within 3 sigma, and two more runs flew the route (docs/results.md, "ArduSub SITL").
#[test]
fn without_a_good_fix_the_vehicle_waits_until_localised_then_flies_the_route() {
    let Some(sitl) = sitl_binary() else { return };
    let r = closed_loop(&sitl, "loose-fix", "", true, 360, Estimates::Oislam, Start::Loose { off_m: 10.0 });
    let texts = texts(&r);
    // The pilot is told (the first notice may come before the follower listens: the heading's
    // "localising next" comes later).
    assert!(texts.iter().any(|t| t.starts_with("oislam:") && t.contains("localising")), "{texts:?}");
    assert!(texts.iter().any(|t| t == "oislam: localised in the map; estimates start"), "never localised: {r:#}");
    let at = |k: &str| r[k].as_f64();
    let (by_hand, first, ekf, guided) =
        (at("by_hand_s"), at("first_estimate_s"), at("ekf_external_nav_s"), at("armed_s"));
    eprintln!(
        "by hand from {by_hand:?} s, the first estimate at {first:?} s, EKF3 on external nav at {ekf:?} s, GUIDED at \
         {guided:?} s from {:.1} m along the route; cross-track {:.2} m, EKF3 {:.2} m and oislam {:.2} m from the \
         truth, {:.2} % of {} estimates within 3 sigma",
        r["guided_from_m"].as_f64().unwrap(),
        r["cross_track_mean_m"].as_f64().unwrap_or(f64::NAN),
        r["ekf_error_mean_m"].as_f64().unwrap_or(f64::NAN),
        r["estimate_error_mean_m"].as_f64().unwrap_or(f64::NAN),
        100.0 * r["consistent_share"].as_f64().unwrap(),
        r["estimates_with_covariance"]
    );
    // Flown by hand before anything went to EKF3, and far enough for the sonar to localise.
    assert!(by_hand.zip(first).is_some_and(|(h, f)| h < f), "no hand-flown leg before the first estimate: {r:#}");
    assert!(r["guided_from_m"].as_f64().unwrap() >= 15.0, "GUIDED took over before the vehicle had moved: {r:#}");
    assert!(ekf.zip(guided).is_some_and(|(e, g)| e <= g), "GUIDED before EKF3 took the estimates: {r:#}");
    // The bar of the run from the paper's fix: the route at the planned pace, 1 m cross-track,
    // depth and 99 % of the estimates within 3 sigma; the first estimate's yaw within 3 deg (the
    // localisation's answer: 2 deg from the paper's fix).
    assert_eq!(r["failures"].as_array().map(Vec::len), Some(0), "not flown as planned: {r:#}");
}

#[test]
fn the_preflight_check_names_what_is_set_wrong_in_sitl() {
    let Some(sitl) = sitl_binary() else { return };
    // The GPS left on, external navigation off, the lever arm 0.4 m from the configuration's.
    let r = closed_loop(
        &sitl,
        "preflight",
        "GPS1_TYPE,1\nVISO_TYPE,0\nVISO_POS_X,0.30\n",
        false,
        12,
        Estimates::Oislam,
        Start::Fix,
    );
    let texts = texts(&r);
    for want in [
        "oislam: VISO_TYPE 0: EKF3 ignores our estimates",
        "oislam: GPS1_TYPE 1: EKF3 will also fuse GPS",
        "oislam: VISO_POS_X 0.30 but the DVL is at -0.10",
    ] {
        assert!(texts.iter().any(|t| t == want), "{want:?} not said: {texts:?}");
    }
}

/// `firmware-params/ardusub-4.7-extnav.params` holds only names this 4.7 build has, and after a
/// boot with it as defaults SITL reads back its values (an unknown name in a defaults file is
/// ignored without a word, so only reading back tells).
#[test]
fn every_name_of_the_4_7_file_exists_in_sitl_with_its_value() {
    use mavlink::dialects::ardupilotmega as mav;
    use std::io::{Read, Write};
    let Some(sitl) = sitl_binary() else { return };
    let starting = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let file = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("firmware-params/ardusub-4.7-extnav.params");
    let wanted: Vec<(String, f32)> = std::fs::read_to_string(&file)
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let (n, v) = l.split_once(',').unwrap();
            (n.trim().to_string(), v.trim().parse().unwrap())
        })
        .collect();
    let dir = common::scratch_dir("sitl-params");
    let instance = free_instance();
    let _sitl = Reaper(
        Command::new(sitl)
            .current_dir(&dir)
            .args(["--model", "vectored", "--speedup", "1", "--home", "40.7455,-74.0252,0,51", "--defaults"])
            .arg(&file)
            .arg(format!("-I{instance}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let addr = ("127.0.0.1", 5760 + 10 * instance);
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    let mut link = loop {
        match std::net::TcpStream::connect(addr) {
            Ok(s) => break s,
            Err(_) if std::time::Instant::now() < deadline => std::thread::sleep(Duration::from_millis(200)),
            Err(e) => panic!("SITL did not open {addr:?}: {e}"),
        }
    };
    drop(starting);
    link.set_read_timeout(Some(Duration::from_millis(100))).unwrap();
    let mut enc = oislam::autopilot::MavlinkEncoder::new();
    let mut framer = oislam::autopilot::intake::MavlinkFramer::new();
    let mut got = std::collections::BTreeMap::<String, f32>::new();
    let mut buf = vec![0u8; 1 << 16];
    let start = std::time::Instant::now();
    let mut next_ask = Duration::from_secs(2);
    while start.elapsed() < Duration::from_secs(30) && !wanted.iter().all(|(n, _)| got.contains_key(n)) {
        // SITL drops requests that come in a burst: ask again for what has not come.
        if start.elapsed() > next_ask {
            next_ask += Duration::from_secs(2);
            for (name, _) in wanted.iter().filter(|(n, _)| !got.contains_key(n)) {
                let mut id = [0u8; 16];
                id[..name.len()].copy_from_slice(name.as_bytes());
                let req = mav::MavMessage::PARAM_REQUEST_READ(mav::PARAM_REQUEST_READ_DATA {
                    param_index: -1,
                    target_system: 1,
                    target_component: 1,
                    param_id: id.into(),
                });
                link.write_all(&enc.encode_message((255, 190), &req)).unwrap();
            }
        }
        if let Ok(n) = link.read(&mut buf) {
            framer.push(&buf[..n]);
        }
        while let Some((_, m)) = framer.next_message() {
            if let mav::MavMessage::PARAM_VALUE(v) = m {
                let name = v.param_id.to_str().unwrap_or("").trim_end_matches('\0').to_string();
                got.insert(name, v.param_value);
            }
        }
    }
    let missing: Vec<&str> = wanted.iter().filter(|(n, _)| !got.contains_key(n)).map(|(n, _)| n.as_str()).collect();
    assert!(missing.is_empty(), "not in this build: {missing:?}");
    for (name, value) in &wanted {
        assert!((got[name] - value).abs() <= 1e-3 * value.abs().max(1.0), "{name}: file {value}, SITL {}", got[name]);
    }
    std::fs::remove_dir_all(&dir).ok();
}
