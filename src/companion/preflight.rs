//! The preflight check no companion does today: on finding the autopilot, read the parameters
//! external navigation needs and say in plain words what is wrong. A name the autopilot does
//! not have is not an error (ArduSub renamed several between 4.5 and 4.7): its other name is
//! asked too, and whichever answers counts.

use mavlink::dialects::ardupilotmega as mav;
use std::collections::BTreeMap;

/// Parameters read, in the order asked. Pairs are the same setting under two versions' names.
const NAMES: [&str; 9] = [
    "VISO_TYPE",
    "EK3_SRC1_POSXY",
    "EK3_SRC1_VELXY",
    "GPS1_TYPE",
    "GPS_TYPE",
    "VISO_POS_X",
    "VISO_POS_Y",
    "COMPASS_DEC",
    "COMPASS_AUTODEC",
];

/// Seconds to wait for the answers before judging on what came.
const ANSWER_WAIT_S: f64 = 5.0;

#[derive(Debug, Default)]
pub struct Preflight {
    asked_at: Option<f64>,
    answers: BTreeMap<String, f32>,
    done: bool,
}

impl Preflight {
    /// The requests to send now (once, when the autopilot is first heard).
    pub fn requests(&mut self, t: f64, target: (u8, u8)) -> Vec<mav::MavMessage> {
        if self.asked_at.is_some() {
            return Vec::new();
        }
        self.asked_at = Some(t);
        NAMES
            .iter()
            .map(|name| {
                let mut id = [0u8; 16];
                id[..name.len()].copy_from_slice(name.as_bytes());
                mav::MavMessage::PARAM_REQUEST_READ(mav::PARAM_REQUEST_READ_DATA {
                    param_index: -1,
                    target_system: target.0,
                    target_component: target.1,
                    param_id: id.into(),
                })
            })
            .collect()
    }

    pub fn answer(&mut self, v: &mav::PARAM_VALUE_DATA) {
        let name = crate::autopilot::intake::param_name(v);
        if NAMES.contains(&name) {
            self.answers.insert(name.to_string(), v.param_value);
        }
    }

    /// Once every name answered or the wait is over: what is wrong, in words (empty: all well).
    /// `lever_arm` is the configured DVL position (x, y) that VISO_POS_X/Y must match.
    pub fn verdict(&mut self, t: f64, lever_arm: (f64, f64)) -> Option<Vec<String>> {
        let asked = self.asked_at?;
        let all = NAMES.iter().all(|n| self.answers.contains_key(*n));
        if self.done || !(all || t - asked >= ANSWER_WAIT_S) || self.answers.is_empty() {
            return None;
        }
        self.done = true;
        let a = &self.answers;
        let mut wrong = Vec::new();
        if let Some(v) = a.get("VISO_TYPE").filter(|v| **v == 0.0) {
            wrong.push(format!("VISO_TYPE {v}: EKF3 ignores our estimates"));
        }
        for name in ["EK3_SRC1_POSXY", "EK3_SRC1_VELXY"] {
            if let Some(v) = a.get(name).filter(|v| **v != 6.0) {
                wrong.push(format!("{name} {v}: not external nav (6)"));
            }
        }
        for name in ["GPS1_TYPE", "GPS_TYPE"] {
            if let Some(v) = a.get(name).filter(|v| **v != 0.0) {
                wrong.push(format!("{name} {v}: EKF3 will also fuse GPS"));
            }
        }
        for (name, want) in [("VISO_POS_X", lever_arm.0), ("VISO_POS_Y", lever_arm.1)] {
            if let Some(v) = a.get(name).filter(|v| (**v as f64 - want).abs() > 0.05) {
                wrong.push(format!("{name} {v:.2} but the DVL is at {want:.2}"));
            }
        }
        // Without GPS ArduPilot cannot look the declination up: the compass heading is off by it.
        let auto = a.get("COMPASS_AUTODEC").is_some_and(|v| *v != 0.0);
        let gps = ["GPS1_TYPE", "GPS_TYPE"].iter().any(|n| a.get(*n).is_some_and(|v| *v != 0.0));
        if auto && !gps && a.get("COMPASS_DEC").is_some_and(|v| *v == 0.0) {
            wrong.push("COMPASS_DEC unset and no GPS: set it".into());
        }
        Some(wrong)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn value(name: &str, v: f32) -> mav::PARAM_VALUE_DATA {
        let mut id = [0u8; 16];
        id[..name.len()].copy_from_slice(name.as_bytes());
        mav::PARAM_VALUE_DATA { param_value: v, param_id: id.into(), ..Default::default() }
    }

    #[test]
    fn says_what_is_wrong_and_ignores_names_the_autopilot_lacks() {
        let mut p = Preflight::default();
        assert_eq!(p.requests(1.0, (1, 1)).len(), NAMES.len());
        assert!(p.requests(2.0, (1, 1)).is_empty(), "asked once");
        // A 4.7 autopilot: GPS1_TYPE answers, GPS_TYPE does not exist.
        for (n, v) in [
            ("VISO_TYPE", 0.0),
            ("EK3_SRC1_POSXY", 6.0),
            ("EK3_SRC1_VELXY", 6.0),
            ("GPS1_TYPE", 1.0),
            ("VISO_POS_X", -0.3),
            ("VISO_POS_Y", 0.0),
            ("COMPASS_DEC", 0.0),
            ("COMPASS_AUTODEC", 1.0),
        ] {
            p.answer(&value(n, v));
        }
        assert_eq!(p.verdict(2.0, (-0.1, 0.0)), None, "still waiting for GPS_TYPE");
        let wrong = p.verdict(6.5, (-0.1, 0.0)).unwrap();
        assert_eq!(
            wrong,
            vec![
                "VISO_TYPE 0: EKF3 ignores our estimates",
                "GPS1_TYPE 1: EKF3 will also fuse GPS",
                "VISO_POS_X -0.30 but the DVL is at -0.10",
            ]
        );
        assert!(wrong.iter().all(|w| w.len() + "oislam: ".len() <= 50), "fits a STATUSTEXT");
        assert_eq!(p.verdict(7.0, (-0.1, 0.0)), None, "said once");
        // All well, and the declination missing without GPS.
        let mut q = Preflight::default();
        q.requests(0.0, (1, 1));
        for (n, v) in [
            ("VISO_TYPE", 1.0),
            ("EK3_SRC1_POSXY", 6.0),
            ("GPS1_TYPE", 0.0),
            ("COMPASS_AUTODEC", 1.0),
            ("COMPASS_DEC", 0.0),
        ] {
            q.answer(&value(n, v));
        }
        assert_eq!(q.verdict(6.0, (-0.1, 0.0)).unwrap(), vec!["COMPASS_DEC unset and no GPS: set it"]);
    }
}
