//! The ArduSub parameter files: well-formed, and the two versions saying the same thing under
//! their own names (`tests/sitl.rs` reads the 4.7 file back from a 4.7 SITL).

use std::collections::BTreeMap;

fn load(name: &str) -> BTreeMap<String, f64> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("firmware-params").join(name);
    let text = std::fs::read_to_string(&path).unwrap();
    let mut out = BTreeMap::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let (k, v) = line.split_once(',').unwrap_or_else(|| panic!("{name}:{}: not NAME,VALUE", i + 1));
        assert!(
            k.chars().all(|c| c.is_ascii_uppercase() || c.is_ascii_digit() || c == '_') && k.len() <= 16,
            "{name}:{}: {k}",
            i + 1
        );
        let v: f64 = v.parse().unwrap_or_else(|_| panic!("{name}:{}: {v} is not a number", i + 1));
        assert!(out.insert(k.to_string(), v).is_none(), "{name}: {k} twice");
    }
    out
}

#[test]
fn both_versions_configure_the_same_navigation() {
    let (v45, v47) = (load("ardusub-4.5-extnav.params"), load("ardusub-4.7-extnav.params"));
    for (k, v) in &v45 {
        match k.as_str() {
            "GPS_TYPE" => assert_eq!(v47["GPS1_TYPE"], *v),
            _ => assert_eq!(v47.get(k), Some(v), "{k}"),
        }
    }
    assert_eq!(v45.len(), v47.len());
    // External nav for horizontal position and velocity, the depth sensor for height.
    assert_eq!((v45["EK3_SRC1_POSXY"], v45["EK3_SRC1_VELXY"], v45["EK3_SRC1_POSZ"]), (6.0, 6.0, 1.0));
    assert_eq!(v45["VISO_TYPE"], 1.0);
    assert!(v45["VISO_DELAY_MS"] <= 250.0);
    // The lever arm equals the dead-reckoning default (the DVL's position), as the README says.
    let dr = oislam::slam::dead_reckoning::DeadReckoningConfig::default();
    assert_eq!((v45["VISO_POS_X"], v45["VISO_POS_Y"]), (dr.dvl_x_m, dr.dvl_y_m));
}
