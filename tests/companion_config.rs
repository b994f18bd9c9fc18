//! The companion configuration: the shipped BlueROV2 example is valid, the defaults are valid,
//! and bad files get errors naming the line or the key, all problems at once.

use oislam::companion::config::{CompanionConfig, ConfigError};

#[test]
fn the_shipped_example_and_the_defaults_are_valid() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("firmware-params/bluerov2-heavy-m750d.toml");
    let c = CompanionConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!((c.autopilot.component_id, c.sonar.beams), (197, 512));
    assert!(c.map.is_some());
    assert!(CompanionConfig::default().problems().is_empty(), "{:?}", CompanionConfig::default().problems());
    // The example's DVL lever arm is the parameter files' VISO_POS.
    assert_eq!(c.slam.dead_reckoning.dvl_x_m, -0.10);
}

#[test]
fn unknown_keys_and_impossible_values_are_clear_errors() {
    let e = CompanionConfig::parse("[sonar]\nrange_m = 30\nbeam = 512\n", "c.toml").unwrap_err().to_string();
    assert!(e.contains("c.toml") && e.contains("line 3") && e.contains("beam"), "{e}");
    let bad = "[autopilot]\nconnection = \"serial:/dev/ttyACM0:7\"\nsystem_id = 255\n[sonar]\nmaster_mode = 2\nrange_m = 60\n[output]\nrate_hz = 2\n[recorder]\nflush_interval_s = 5\n";
    match CompanionConfig::parse(bad, "bad.toml") {
        Err(ConfigError::Invalid { problems, .. }) => {
            let all = problems.join("\n");
            for key in [
                "autopilot.connection",
                "autopilot.system_id",
                "sonar.range_m",
                "output.rate_hz",
                "recorder.flush_interval_s",
            ] {
                assert!(all.contains(key), "{key} missing from:\n{all}");
            }
            assert_eq!(problems.len(), 5, "{all}");
        }
        other => panic!("{other:?}"),
    }
    for (conn, ok) in [
        ("tcpout:127.0.0.1:5777", true),
        ("udpin:0.0.0.0:14550", true),
        ("serial:/dev/ttyAMA0:115200", true),
        ("udpin:0.0.0.0:99999", false),
        ("tcp:1.2.3.4:5760", false),
        ("udpin::14550", false),
    ] {
        let text = format!("[autopilot]\nconnection = \"{conn}\"\n");
        assert_eq!(CompanionConfig::parse(&text, "c.toml").is_ok(), ok, "{conn}");
    }
}
