//! The BlueOS extension without Docker (none runs here): the labels BlueOS reads from
//! `blueos/Dockerfile`, and the image's root directory as `blueos/rootfs.sh` assembles it
//! (here for this machine's target, with the ONNX Runtime library already installed), run.

mod common;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

/// LABEL key=value lines: single-quoted values as written, double-quoted ones unescaped.
fn labels(dockerfile: &str) -> BTreeMap<String, String> {
    dockerfile
        .lines()
        .filter_map(|l| l.strip_prefix("LABEL "))
        .filter_map(|l| l.split_once('='))
        .map(|(k, v)| {
            let v = if let Some(q) = v.strip_prefix('\'').and_then(|v| v.strip_suffix('\'')) {
                q.to_string()
            } else {
                v.trim_matches('"').replace("\\\"", "\"")
            };
            (k.to_string(), v)
        })
        .collect()
}

fn json(labels: &BTreeMap<String, String>, key: &str) -> serde_json::Value {
    let text = labels.get(key).unwrap_or_else(|| panic!("no {key} label")).replace("${REPOSITORY}", "owner/name");
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("label {key} is not JSON ({e}): {text}"))
}

#[test]
fn the_dockerfile_carries_the_labels_blueos_reads() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dockerfile = std::fs::read_to_string(root.join("blueos/Dockerfile")).unwrap();
    let l = labels(&dockerfile);
    assert_eq!(l["version"], env!("CARGO_PKG_VERSION"), "the image's version is the crate's");
    assert_eq!(l["type"], "device-integration");
    assert!(json(&l, "tags").as_array().is_some_and(|t| !t.is_empty()));
    assert!(json(&l, "authors").as_array().is_some_and(|a| a.iter().all(|x| x["name"].is_string())));
    assert!(json(&l, "company")["name"].is_string());
    assert!(l["readme"].contains("{tag}") && l["readme"].contains("${REPOSITORY}"), "{}", l["readme"]);
    assert!(json(&l, "links").as_object().is_some_and(|o| !o.is_empty()));
    assert!(l["requirements"].starts_with("core >="), "{}", l["requirements"]);
    let p = json(&l, "permissions");
    // Host networking: the Oculus's status broadcast (UDP 52102), its data port (TCP 52100),
    // the router on loopback and the page's port, all as on the host.
    assert_eq!(p["HostConfig"]["NetworkMode"], "host", "{p}");
    let binds: Vec<&str> = p["HostConfig"]["Binds"].as_array().unwrap().iter().filter_map(|b| b.as_str()).collect();
    assert!(binds.contains(&"/usr/blueos/extensions/oislam:/usr/blueos/extensions/oislam"), "{binds:?}");
    assert!(dockerfile.contains("ENTRYPOINT [\"/opt/oislam/bin/start\"]"));
    assert!(dockerfile.contains("COPY --from=build /rootfs/ /"), "the last stage holds the assembled root only");
}

#[test]
fn the_assembled_root_holds_the_binary_the_model_the_library_and_the_page() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let lib = Command::new("python3")
        .args(["-c", "import onnxruntime, glob, os; print(glob.glob(os.path.dirname(onnxruntime.__file__) + '/capi/libonnxruntime.so.*')[0])"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
    let Some(lib) = lib else {
        eprintln!("SKIPPED: the onnxruntime wheel is not installed (.ci/setup), so the image cannot be assembled here");
        return;
    };
    if !root.join("web/node_modules/leaflet/dist/leaflet.js").exists() {
        eprintln!("SKIPPED: web/node_modules is not installed (npm ci in web/; .ci/setup does it)");
        return;
    }
    let out = common::scratch_dir("rootfs");
    let target = format!("{}-unknown-linux-gnu", std::env::consts::ARCH);
    let status = Command::new("bash")
        .arg(root.join("blueos/rootfs.sh"))
        .args([&target, env!("CARGO_BIN_EXE_oislam"), out.to_str().unwrap()])
        .env("ONNXRUNTIME_LIB", &lib)
        .status()
        .unwrap();
    assert!(status.success());
    let opt = out.join("opt/oislam");
    let mut files: Vec<String> =
        walk(&out).iter().map(|p| p.strip_prefix(&out).unwrap().display().to_string()).collect();
    files.sort();
    let lib_name = Path::new(&lib).file_name().unwrap().to_str().unwrap();
    let expected = [
        "opt/oislam/bin/oislam".to_string(),
        "opt/oislam/bin/start".into(),
        format!("opt/oislam/bin/{lib_name}"),
        "opt/oislam/models/oislam-unet.onnx".into(),
        "opt/oislam/share/oislam/companion.toml".into(),
        "opt/oislam/share/oislam/web/app.js".into(),
        "opt/oislam/share/oislam/web/index.html".into(),
        "opt/oislam/share/oislam/web/node_modules/leaflet/dist/leaflet.css".into(),
        "opt/oislam/share/oislam/web/node_modules/leaflet/dist/leaflet.js".into(),
        "opt/oislam/share/oislam/web/style.css".into(),
    ];
    let mut expected = expected.to_vec();
    expected.sort();
    assert_eq!(files, expected, "the image holds exactly these");
    use std::os::unix::fs::PermissionsExt;
    for exe in ["bin/oislam", "bin/start"] {
        assert!(std::fs::metadata(opt.join(exe)).unwrap().permissions().mode() & 0o111 != 0, "{exe} is not executable");
    }
    assert!(Command::new("sh").arg("-n").arg(opt.join("bin/start")).status().unwrap().success());
    // The assembled binary runs and takes the configuration a first start puts in the bind.
    let version = Command::new(opt.join("bin/oislam")).arg("--version").output().unwrap();
    assert_eq!(String::from_utf8_lossy(&version.stdout).trim(), format!("oislam {}", env!("CARGO_PKG_VERSION")));
    let check = Command::new(opt.join("bin/oislam"))
        .args(["config", "check"])
        .arg(opt.join("share/oislam/companion.toml"))
        .output()
        .unwrap();
    assert!(check.status.success(), "{}", String::from_utf8_lossy(&check.stderr));
    assert!(String::from_utf8_lossy(&check.stdout).contains("udpin:127.0.0.1:14770"));
    std::fs::remove_dir_all(&out).ok();
}

fn walk(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() { out.extend(walk(&p)) } else { out.push(p) }
    }
    out
}
