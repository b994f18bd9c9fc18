//! What the companion sends to ArduSub: its heartbeat (an onboard controller in the vehicle's
//! system, component 197 VISUAL_INERTIAL_ODOMETRY, never sysid 255), the position estimate as
//! VISION_POSITION_ESTIMATE with the MAVLink 2 extension fields (covariance, reset_counter),
//! and STATUSTEXT for the operator.

use crate::geometry::Mat3;
use mavlink::dialects::ardupilotmega as mav;

/// MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY.
pub const COMPANION_COMPID: u8 = 197;

/// One position estimate in the EKF's frame: NED metres from the EKF origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionEstimate {
    pub time_usec: u64,
    pub north: f64,
    pub east: f64,
    pub depth: f64,
    pub roll: f64,
    pub pitch: f64,
    pub yaw: f64,
    /// Covariance of (north, east, yaw).
    pub planar_covariance: Mat3,
    /// Variances the companion does not estimate itself (depth from the Bar30, attitude from the
    /// AHRS): stated so that the 6 x 6 matrix is complete.
    pub depth_variance: f64,
    pub attitude_variance: f64,
    /// Incremented only when the estimate jumps on purpose (a loop closure moved it).
    pub reset_counter: u8,
}

impl PositionEstimate {
    /// The 21 covariance entries over (x, y, z, roll, pitch, yaw).
    pub fn covariance(&self) -> [f32; 21] {
        let mut full = [[0.0f64; 6]; 6];
        let map = [0usize, 1, 5];
        for (a, &i) in map.iter().enumerate() {
            for (b, &j) in map.iter().enumerate() {
                full[i][j] = self.planar_covariance[(a, b)];
            }
        }
        full[2][2] = self.depth_variance;
        full[3][3] = self.attitude_variance;
        full[4][4] = self.attitude_variance;
        let mut out = [0.0f32; 21];
        let mut k = 0;
        for (i, row) in full.iter().enumerate() {
            for v in &row[i..] {
                out[k] = *v as f32;
                k += 1;
            }
        }
        out
    }

    pub fn message(&self) -> mav::MavMessage {
        mav::MavMessage::VISION_POSITION_ESTIMATE(mav::VISION_POSITION_ESTIMATE_DATA {
            usec: self.time_usec,
            x: self.north as f32,
            y: self.east as f32,
            z: self.depth as f32,
            roll: self.roll as f32,
            pitch: self.pitch as f32,
            yaw: self.yaw as f32,
            covariance: self.covariance(),
            reset_counter: self.reset_counter,
        })
    }
}

impl PositionEstimate {
    /// The same estimate as ODOMETRY, in the only frame pair EKF3 accepts (LOCAL_FRD for the
    /// position, BODY_FRD for the velocity), with the DVL's body velocity.
    pub fn odometry_message(&self, body_velocity: [f64; 3]) -> mav::MavMessage {
        let (hr, hp, hy) = (self.roll / 2.0, self.pitch / 2.0, self.yaw / 2.0);
        let (sr, cr, sp, cp, sy, cy) = (hr.sin(), hr.cos(), hp.sin(), hp.cos(), hy.sin(), hy.cos());
        let q = [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ];
        mav::MavMessage::ODOMETRY(mav::ODOMETRY_DATA {
            time_usec: self.time_usec,
            frame_id: mav::MavFrame::MAV_FRAME_LOCAL_FRD,
            child_frame_id: mav::MavFrame::MAV_FRAME_BODY_FRD,
            x: self.north as f32,
            y: self.east as f32,
            z: self.depth as f32,
            q: q.map(|v| v as f32),
            vx: body_velocity[0] as f32,
            vy: body_velocity[1] as f32,
            vz: body_velocity[2] as f32,
            pose_covariance: self.covariance(),
            // Unknown: EKF3 ignores it, and NaN says so.
            velocity_covariance: [f32::NAN; 21],
            reset_counter: self.reset_counter,
            estimator_type: mav::MavEstimatorType::MAV_ESTIMATOR_TYPE_VIO,
            quality: 100,
            ..Default::default()
        })
    }
}

/// The companion's 1 Hz heartbeat.
pub fn companion_heartbeat() -> mav::MavMessage {
    mav::MavMessage::HEARTBEAT(mav::HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: mav::MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: mav::MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: mav::MavModeFlag::empty(),
        system_status: mav::MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// A STATUSTEXT (text cut to the field's 50 bytes on a character boundary).
pub fn status_text(severity: mav::MavSeverity, text: &str) -> mav::MavMessage {
    status_texts(severity, &text[..boundary(text, 50)], 0).remove(0)
}

/// The largest character boundary of `text` at or below `at`.
fn boundary(text: &str, at: usize) -> usize {
    let mut end = text.len().min(at);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    end
}

/// A text as STATUSTEXT: one message when it fits the 50-byte field, otherwise MAVLink 2
/// chunks sharing the nonzero `id`, numbered by `chunk_seq` (a text filling its last chunk
/// exactly gets an empty one after it, so the receiver knows it ended).
pub fn status_texts(severity: mav::MavSeverity, text: &str, id: u16) -> Vec<mav::MavMessage> {
    let message = |part: &str, id: u16, chunk_seq: u8| {
        let mut bytes = [0u8; 50];
        bytes[..part.len()].copy_from_slice(part.as_bytes());
        mav::MavMessage::STATUSTEXT(mav::STATUSTEXT_DATA { severity, text: bytes.into(), id, chunk_seq })
    };
    if text.len() <= 50 || id == 0 {
        return vec![message(&text[..boundary(text, 50)], 0, 0)];
    }
    let mut out = Vec::new();
    let (mut rest, mut last_full) = (text, false);
    while !rest.is_empty() && out.len() < 255 {
        let end = boundary(rest, 50);
        out.push(message(&rest[..end], id, out.len() as u8));
        last_full = end == 50;
        rest = &rest[end..];
    }
    if last_full {
        out.push(message("", id, out.len() as u8));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parts(m: &[mav::MavMessage]) -> Vec<(String, u16, u8)> {
        m.iter()
            .map(|m| match m {
                mav::MavMessage::STATUSTEXT(t) => (t.text.to_str().unwrap().to_string(), t.id, t.chunk_seq),
                _ => panic!("{m:?}"),
            })
            .collect()
    }

    #[test]
    fn long_texts_go_out_in_chunks_and_short_ones_whole() {
        let sev = mav::MavSeverity::MAV_SEVERITY_INFO;
        assert_eq!(parts(&status_texts(sev, "oislam: sonar lost", 7)), vec![("oislam: sonar lost".into(), 0, 0)]);
        let long = "oislam: EKF origin 40.7460000 -74.0255000 (set from map)";
        let p = parts(&status_texts(sev, long, 7));
        assert_eq!(p.len(), 2);
        assert_eq!((p[0].1, p[0].2, p[1].1, p[1].2), (7, 0, 7, 1));
        assert_eq!(format!("{}{}", p[0].0, p[1].0), long);
        // Exactly one chunk's worth: an empty chunk ends it.
        let fifty = "x".repeat(100);
        assert_eq!(parts(&status_texts(sev, &fifty, 3)).last().unwrap(), &(String::new(), 3, 2));
        // Never split inside a character.
        let wide = "é".repeat(40);
        let p = parts(&status_texts(sev, &wide, 1));
        assert_eq!(p.iter().map(|x| x.0.as_str()).collect::<String>(), wide);
        // The single-message form still cuts at 50 bytes.
        assert!(
            matches!(status_text(sev, long), mav::MavMessage::STATUSTEXT(t) if t.id == 0 && t.text.to_str().unwrap().len() == 50)
        );
    }
}
