//! The pilot's web page over `oislam replay --http` of a simulated mission with its overhead
//! map: the JSON routes (BlueOS's /register_service, /state, /events, the map's tiles) over
//! loopback, then a real headless Chromium (Debian's, driven by playwright-core from npm) on the
//! page: no console errors, the track and the status move during the run, a reload shows the
//! same, and a screenshot at the end.

mod common;

use common::Reaper;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

const CHANNEL: &str = r#"format = "oislam-trajectory"
version = 1
name = "channel"
world = "val-marina"
depth_m = 2.0
speed_mps = 0.8
loops = 1
closed = false
waypoints = [[30.0, 52.0], [47.0, 46.0], [47.0, 16.0], [51.0, 16.0]]
"#;

/// One HTTP/1.1 GET: (status line, body bytes).
fn get(addr: &str, path: &str) -> (String, Vec<u8>) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(s, "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").unwrap();
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).unwrap();
    let split = raw.windows(4).position(|w| w == b"\r\n\r\n").expect("a header");
    let head = String::from_utf8_lossy(&raw[..split]).to_string();
    let body = raw[split + 4..].to_vec();
    // Chunked bodies (axum's JSON is not; tiles and files are sized): undo the framing.
    let body = if head.to_ascii_lowercase().contains("transfer-encoding: chunked") { unchunk(&body) } else { body };
    (head.lines().next().unwrap_or_default().to_string(), body)
}

fn unchunk(mut b: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    while let Some(eol) = b.windows(2).position(|w| w == b"\r\n") {
        let n = usize::from_str_radix(String::from_utf8_lossy(&b[..eol]).trim(), 16).unwrap_or(0);
        if n == 0 {
            break;
        }
        out.extend(&b[eol + 2..eol + 2 + n]);
        b = &b[eol + 4 + n..];
    }
    out
}

fn json(addr: &str, path: &str) -> serde_json::Value {
    let (status, body) = get(addr, path);
    assert!(status.contains("200"), "{path}: {status}");
    serde_json::from_slice(&body).unwrap_or_else(|e| panic!("{path}: {e}: {}", String::from_utf8_lossy(&body)))
}

fn oislam(dir: &Path, args: &[&str]) {
    let out = Command::new(env!("CARGO_BIN_EXE_oislam")).current_dir(dir).args(args).output().unwrap();
    assert!(out.status.success(), "oislam {args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn the_page_follows_a_replay_in_chromium() {
    let dir = common::scratch_dir("web-view");
    std::fs::write(dir.join("channel.toml"), CHANNEL).unwrap();
    oislam(&dir, &["sim", "--world", "val-marina", "--trajectory", "channel.toml", "--out", "sim"]);
    // The companion configuration: the simulation's map as its [map].
    let map: toml::Table = toml::from_str(&std::fs::read_to_string(dir.join("sim/map.toml")).unwrap()).unwrap();
    let config = toml::Table::from_iter([("map".to_string(), toml::Value::Table(map))]);
    std::fs::write(dir.join("sim/companion.toml"), toml::to_string(&config).unwrap()).unwrap();

    let child = Command::new(env!("CARGO_BIN_EXE_oislam"))
        .current_dir(&dir)
        .args(["replay", "sim/mission.oisrec", "--config", "sim/companion.toml", "--out", "replay"])
        .args(["--http", "127.0.0.1:0", "--speed", "3"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut replay = Reaper(child);
    let mut lines = BufReader::new(replay.0.stdout.take().unwrap()).lines();
    let said = lines.next().expect("the replay said nothing").unwrap();
    let addr = said
        .strip_prefix("web view on http://")
        .and_then(|r| r.split('/').next())
        .unwrap_or_else(|| panic!("{said}"))
        .to_string();
    // The rest of what it says, read on, so that it never blocks on a full pipe.
    let (said_tx, said_rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || lines.map_while(Result::ok).for_each(|l| drop(said_tx.send(l))));

    let service = json(&addr, "/register_service");
    for key in ["name", "description", "icon", "company", "version", "webpage", "api"] {
        assert!(service[key].is_string(), "/register_service lacks {key}: {service}");
    }
    assert_eq!(service["name"], "oislam");
    assert!(service["icon"].as_str().unwrap().starts_with("mdi-"), "{service}");
    let info = json(&addr, "/map.json");
    let bounds = info["bounds"].as_array().expect("the map's bounds");
    let (south, north) = (bounds[0][0].as_f64().unwrap(), bounds[1][0].as_f64().unwrap());
    assert!(north - south > 50.0, "{info}");
    // The tile over the map's middle at 1 px/m is an image; beside the map, a clear one.
    let (east, centre) =
        (0.5 * (bounds[0][1].as_f64().unwrap() + bounds[1][1].as_f64().unwrap()), 0.5 * (south + north));
    let (x, y) = ((east / 256.0).floor() as i64, (-centre / 256.0).floor() as i64);
    let (status, png) = get(&addr, &format!("/map/tiles/0/{x}/{y}"));
    assert!(status.contains("200") && png.starts_with(b"\x89PNG"), "{status}");
    let (status, _) = get(&addr, "/map/tiles/9/0/0");
    assert!(status.contains("404"), "zoom 9 is out of range: {status}");
    // Server-sent events: the current snapshot comes first.
    let mut events = TcpStream::connect(&addr).unwrap();
    events.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(events, "GET /events HTTP/1.1\r\nHost: {addr}\r\n\r\n").unwrap();
    let mut seen = String::new();
    let mut buf = [0u8; 4096];
    while !seen.contains("\ndata: {") || !seen[seen.find("\ndata: {").unwrap()..].contains('\n') {
        let n = events.read(&mut buf).unwrap();
        assert!(n > 0, "the event stream ended: {seen}");
        seen.push_str(&String::from_utf8_lossy(&buf[..n]));
    }
    assert!(seen.contains("text/event-stream") && seen.contains("event: view"), "{seen}");
    drop(events);
    let early = json(&addr, "/state");

    let page = dir.join("page.png");
    let web = Path::new(env!("CARGO_MANIFEST_DIR")).join("web");
    let driver = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peers/web_view.cjs");
    let chromium = std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    let ready = Path::new(&chromium).exists()
        && web.join("node_modules/playwright-core").exists()
        && Command::new("node").arg("--version").output().is_ok_and(|o| o.status.success());
    if ready {
        let out =
            Command::new("node").arg(&driver).arg(format!("http://{addr}/")).arg(&page).arg(&web).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let seen: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        eprintln!("{seen:#}");
        assert_eq!(seen["errors"], serde_json::json!([]), "console errors");
        let keyframes = |s: &str| seen[s]["status"]["keyframes"].as_str().unwrap().parse::<u64>().unwrap();
        let sent = |s: &str| {
            seen[s]["status"]["estimates"].as_str().unwrap().split(' ').next().unwrap().parse::<u64>().unwrap()
        };
        assert!(keyframes("second") > keyframes("first") && keyframes("last") >= keyframes("second"), "{seen}");
        assert!(sent("last") > sent("first"), "{seen}");
        let track = |s: &str| seen[s]["track"].as_str().unwrap().to_string();
        assert!(!track("first").is_empty() && track("last") != track("first"), "the track did not move: {seen}");
        assert!(seen["last"]["tiles"].as_u64().unwrap() > 0, "no map tiles drawn: {seen}");
        assert_eq!(seen["reloaded"]["status"], seen["last"]["status"], "a reload shows something else");
        assert!(std::fs::metadata(&page).unwrap().len() > 10_000, "the screenshot is empty");
        // docs/img/make.sh keeps it for the guide.
        if let Some(keep) = std::env::var_os("OISLAM_SCREENSHOT") {
            std::fs::copy(&page, keep).unwrap();
        }
    } else {
        eprintln!(
            "SKIPPED the browser check: needs {chromium} (Debian's chromium), node, and web/node_modules (npm ci in web/; .ci/setup test does both)"
        );
    }
    // The run ends, and the page keeps its last state.
    let mut said = Vec::new();
    while !said.iter().any(|l: &String| l.contains("replay done")) {
        said.push(said_rx.recv_timeout(Duration::from_secs(120)).unwrap_or_else(|_| panic!("no end: {said:?}")));
    }
    let state = json(&addr, "/state");
    assert!(state["status"]["keyframes"].as_u64() > early["status"]["keyframes"].as_u64(), "{state}");
    // The last snapshot is the run's end: as many keyframes as the replay wrote.
    let written = std::fs::read_to_string(dir.join("replay/keyframes.tum")).unwrap();
    let written = written.lines().filter(|l| !l.starts_with('#') && !l.trim().is_empty()).count();
    assert_eq!(state["status"]["keyframes"].as_u64(), Some(written as u64), "{}", state["status"]);
    assert!(!state["track"].as_array().unwrap().is_empty() && !state["map_points"].as_array().unwrap().is_empty());
    assert!(state["status"]["oi_accepted"].as_u64().unwrap() > 0, "no OI factor on the page: {}", state["status"]);
    assert_eq!(state["fan"].as_array().unwrap().len(), 18, "{}", state["fan"]);

    let pid = replay.0.id().to_string();
    assert!(Command::new("kill").args(["-INT", &pid]).status().unwrap().success());
    let status = replay.0.wait().unwrap();
    assert!(status.success(), "the replay did not stop cleanly on SIGINT");
    assert!(dir.join("replay/keyframes.tum").exists(), "{said:?}");
    std::fs::remove_dir_all(&dir).ok();
}
