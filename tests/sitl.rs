//! oislam against ArduPilot's own ArduSub SITL (hil/sitl/README.md): SITL is the vehicle and the
//! EKF, `oislam-hil sonar --follow --drive` the sonar, the DVL and the pilot, `oislam run` the
//! companion. Runs when `ARDUSUB_SITL` names an `ardusub` binary; says SKIPPED otherwise.

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

struct Reaper(Child);

impl Drop for Reaper {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn ekf3_navigates_on_oislam_in_ardusub_sitl() {
    let Some(sitl) = std::env::var_os("ARDUSUB_SITL") else {
        eprintln!("SKIPPED: set ARDUSUB_SITL to an ardusub SITL binary to run this test");
        return;
    };
    let hil = PathBuf::from(env!("CARGO_BIN_EXE_oislam")).with_file_name("oislam-hil");
    assert!(hil.exists(), "{} not built (cargo test --workspace)", hil.display());
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let dir = std::env::temp_dir().join(format!("oislam-sitl-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let home = Command::new(&hil)
        .args(["sitl-home", "--world", "val-marina", "--trajectory", "fly-through-lr", "--companion-config"])
        .arg(dir.join("companion.toml"))
        .output()
        .unwrap();
    assert!(home.status.success());
    let home = String::from_utf8(home.stdout).unwrap().trim().to_string();
    let defaults = format!(
        "{},{}",
        root.join("firmware-params/ardusub-4.5-extnav.params").display(),
        root.join("hil/sitl/sitl-extra.params").display()
    );
    let _sitl = Reaper(
        Command::new(sitl)
            .current_dir(&dir)
            .args(["-S", "--model", "vectored", "--speedup", "1", "--home", &home, "--defaults", &defaults, "-I0"])
            .stdout(Stdio::null())
            .spawn()
            .unwrap(),
    );
    std::thread::sleep(Duration::from_secs(3));
    let _companion = Reaper(
        Command::new(env!("CARGO_BIN_EXE_oislam"))
            .current_dir(&dir)
            .args(["run", "--config", "companion.toml", "--out", "out"])
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    std::thread::sleep(Duration::from_secs(2));
    let follow = Command::new(&hil)
        .current_dir(&dir)
        .args(["sonar", "--world", "val-marina", "--trajectory", "fly-through-lr", "--tcp", "127.0.0.1:52100"])
        .args(["--status-to", "127.0.0.1:52102", "--follow", "127.0.0.1:5762", "--drive", "--duration", "120"])
        .args(["--report", "follow.json"])
        .output()
        .unwrap();
    assert!(follow.status.success(), "{}", String::from_utf8_lossy(&follow.stderr));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("follow.json")).unwrap()).unwrap();
    eprintln!("{r:#}");
    assert!(r["sim_states"].as_u64().unwrap() > 1000, "SIM_STATE did not flow");
    let texts: Vec<&str> = r["status_texts"].as_array().unwrap().iter().filter_map(|t| t.as_str()).collect();
    assert!(texts.iter().any(|t| t.contains("using external nav")), "EKF3 never took the estimates: {texts:?}");
    assert!(r["cross_track_mean_m"].as_f64().unwrap() < 3.0, "{r}");
}
