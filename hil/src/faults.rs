//! Timed fault scenarios (`--faults FILE`, TOML):
//!
//! ```toml
//! [[fault]]
//! at_s = 60          # mission seconds
//! kind = "sonar_silent"
//! duration_s = 5
//! ```
//!
//! Kinds: `sonar_tcp_reset` (instantaneous), `sonar_silent`, `sonar_overheat`,
//! `mavlink_loss`, `mavlink_duplicate`, `mavlink_reorder`, `mavlink_corrupt` (each frame hit
//! with `probability`, default 0.3), `link_outage` (nothing in or out), `dvl_dropout`.

use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    SonarTcpReset,
    SonarSilent,
    SonarOverheat,
    MavlinkLoss,
    MavlinkDuplicate,
    MavlinkReorder,
    MavlinkCorrupt,
    LinkOutage,
    DvlDropout,
}

fn default_probability() -> f64 {
    0.3
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fault {
    pub at_s: f64,
    pub kind: FaultKind,
    #[serde(default)]
    pub duration_s: f64,
    #[serde(default = "default_probability")]
    pub probability: f64,
}

impl Fault {
    pub fn active(&self, sim_t: f64) -> bool {
        sim_t >= self.at_s && sim_t < self.at_s + self.duration_s
    }
    pub fn end_s(&self) -> f64 {
        self.at_s + self.duration_s
    }
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultScenario {
    #[serde(default)]
    pub fault: Vec<Fault>,
}

impl FaultScenario {
    pub fn load(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        Self::parse(&text).map_err(|e| format!("{}: {e}", path.display()))
    }

    pub fn parse(text: &str) -> Result<Self, String> {
        let s: FaultScenario = toml::from_str(text).map_err(|e| e.to_string())?;
        for (i, f) in s.fault.iter().enumerate() {
            if !(f.at_s.is_finite() && f.at_s >= 0.0) {
                return Err(format!("fault {}: at_s {} must be a time >= 0", i + 1, f.at_s));
            }
            if !(f.duration_s.is_finite() && f.duration_s >= 0.0) {
                return Err(format!("fault {}: duration_s {} must be >= 0", i + 1, f.duration_s));
            }
            if f.kind != FaultKind::SonarTcpReset && f.duration_s == 0.0 {
                return Err(format!("fault {}: {:?} needs a duration_s", i + 1, f.kind));
            }
            if !(0.0..=1.0).contains(&f.probability) {
                return Err(format!("fault {}: probability {} is not in 0..=1", i + 1, f.probability));
            }
        }
        Ok(s)
    }

    /// The default scenario, one of each kind, spread over a mission of `length_s` seconds.
    pub fn default_for(length_s: f64) -> Self {
        use FaultKind::*;
        let kinds: [(FaultKind, f64); 9] = [
            (SonarTcpReset, 0.0),
            (SonarSilent, 5.0),
            (SonarOverheat, 20.0),
            (MavlinkLoss, 10.0),
            (MavlinkDuplicate, 10.0),
            (MavlinkReorder, 10.0),
            (MavlinkCorrupt, 10.0),
            (LinkOutage, 3.0),
            (DvlDropout, 10.0),
        ];
        let gap = length_s / (kinds.len() + 1) as f64;
        Self {
            fault: kinds
                .iter()
                .enumerate()
                .map(|(i, &(kind, duration_s))| Fault {
                    at_s: gap * (i + 1) as f64,
                    kind,
                    duration_s: duration_s.min(gap * 0.5),
                    probability: default_probability(),
                })
                .collect(),
        }
    }

    pub fn any_active(&self, kind: FaultKind, sim_t: f64) -> Option<&Fault> {
        self.fault.iter().find(|f| f.kind == kind && f.active(sim_t))
    }
}
