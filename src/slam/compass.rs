//! The heading the SLAM dead-reckons with: the AHRS yaw as it comes, or the AHRS yaw held to the
//! magnetometer's own heading by a complementary filter.
//!
//! Why the magnetometer: when EKF3 fuses the companion's positions and velocities (external
//! navigation), its yaw is no longer independent of ours. In ArduSub SITL it swung up to 9 deg
//! off the truth while arming and diving and wandered by 10 deg over a route, and a companion
//! that dead-reckons with it follows it. The magnetometer (RAW_IMU, tilt-compensated with the
//! gravity's direction, plus the site's declination) is a compass EKF3 has not touched. It is
//! noisy from sample to sample, so it only sets the slow part: the heading is the AHRS yaw plus
//! an offset that follows (magnetometer heading - AHRS yaw) with a time constant of tens of
//! seconds. The gyro-driven AHRS keeps the turns; the magnetometer keeps the heading.
//!
//! The tilt comes from the accelerometer (RAW_IMU's specific force, smoothed: at an ROV's
//! accelerations it points along gravity to a fraction of a degree), not from the AHRS. In SITL
//! EKF3's pitch sat 1 deg off for the first 90 s of flight, and at an inclination of 66 deg
//! that turned the magnetometer's heading by 2-4 deg; with the accelerometer's tilt it was
//! within 0.2 deg (docs/results.md). Without IMU samples the AHRS's roll and pitch stand in.

use crate::geometry::wrap_angle;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum HeadingSource {
    /// The autopilot's ATTITUDE yaw (EKF3's).
    #[default]
    Ahrs,
    /// ATTITUDE's yaw held to RAW_IMU's magnetometer heading.
    Magnetometer,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HeadingConfig {
    pub source: HeadingSource,
    /// Magnetic declination at the site, degrees east. None: the autopilot's COMPASS_DEC (read
    /// by the preflight check; its PARAM_VALUE is in the recording, so a replay learns it too).
    pub declination_deg: Option<f64>,
    /// How slowly the offset follows the magnetometer, seconds.
    pub time_constant_s: f64,
    /// A magnetometer heading this far (degrees) from the filtered one is a disturbance (steel
    /// nearby, a thruster at full power) and is skipped.
    pub max_innovation_deg: f64,
    /// Smoothing of the accelerometer's specific force for the tilt, seconds.
    pub tilt_smoothing_s: f64,
}

impl Default for HeadingConfig {
    fn default() -> Self {
        Self {
            source: HeadingSource::Ahrs,
            declination_deg: None,
            time_constant_s: 20.0,
            max_innovation_deg: 30.0,
            tilt_smoothing_s: 1.0,
        }
    }
}

/// Counts for the report.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct CompassStats {
    pub magnetometer_samples: u64,
    /// Used in the filter.
    pub fused: u64,
    /// Skipped: no declination yet, no attitude near the sample's time, a zero field, or too far.
    pub without_declination: u64,
    pub without_attitude: u64,
    pub degenerate: u64,
    pub disturbed: u64,
    /// Tilt-compensated with the AHRS's roll and pitch for want of accelerometer samples.
    pub tilt_from_ahrs: u64,
    /// Restarts of the filter after readings stayed far off for a time constant (an AHRS yaw
    /// reset).
    pub restarts: u64,
    /// The last offset (degrees) of the magnetometer's heading from the AHRS yaw (put on the
    /// yaw only with `source = "magnetometer"`).
    pub offset_deg: f64,
}

/// The latest AHRS attitude, on the autopilot's boot clock.
#[derive(Debug, Clone, Copy)]
struct Attitude {
    time_boot_s: f64,
    roll: f64,
    pitch: f64,
    yaw: f64,
    yaw_rate: f64,
}

/// An AHRS or accelerometer sample farther than this from the magnetometer's is not used with it.
const MAX_ATTITUDE_AGE_S: f64 = 0.2;

/// Body FRD specific force (m/s^2) to roll and pitch: at rest it is (0, 0, -g) when level.
fn tilt_of(f: [f64; 3]) -> Option<(f64, f64)> {
    let [x, y, z] = f;
    let horizontal = y.hypot(z);
    (x.hypot(horizontal) > 1.0).then(|| ((-y).atan2(-z), x.atan2(horizontal)))
}

#[derive(Debug, Clone)]
pub struct CompassHeading {
    config: HeadingConfig,
    /// From the autopilot's COMPASS_DEC, radians, when the configuration gives none.
    autopilot_declination: Option<f64>,
    attitude: Option<Attitude>,
    /// The smoothed specific force and its boot time.
    specific_force: Option<([f64; 3], f64)>,
    /// (offset, samples fused so far, boot time of the last fused sample).
    offset: Option<(f64, u64, f64)>,
    /// Since when every reading has been too far off to fuse.
    disturbed_since: Option<f64>,
    pub stats: CompassStats,
}

impl CompassHeading {
    pub fn new(config: HeadingConfig) -> Self {
        Self {
            config,
            autopilot_declination: None,
            attitude: None,
            specific_force: None,
            offset: None,
            disturbed_since: None,
            stats: CompassStats::default(),
        }
    }

    /// An accelerometer sample (RAW_IMU's): body FRD specific force, m/s^2.
    pub fn add_specific_force(&mut self, time_boot_s: f64, f: [f64; 3]) {
        if !(time_boot_s.is_finite() && f.iter().all(|v| v.is_finite())) {
            return;
        }
        let smoothed = match self.specific_force {
            Some((s, last)) if (0.0..=1.0).contains(&(time_boot_s - last)) => {
                let gain = 1.0 - (-(time_boot_s - last) / self.config.tilt_smoothing_s.max(1e-3)).exp();
                [0, 1, 2].map(|i| s[i] + gain * (f[i] - s[i]))
            }
            _ => f,
        };
        self.specific_force = Some((smoothed, time_boot_s));
    }

    /// The autopilot's COMPASS_DEC (radians), when it answers.
    pub fn set_autopilot_declination(&mut self, radians: f64) {
        if radians.is_finite() {
            self.autopilot_declination = Some(radians);
        }
    }

    fn declination(&self) -> Option<f64> {
        self.config.declination_deg.map(f64::to_radians).or(self.autopilot_declination)
    }

    /// An ATTITUDE sample; returns the yaw to dead-reckon with.
    pub fn add_attitude(&mut self, time_boot_s: f64, roll: f64, pitch: f64, yaw: f64, yaw_rate: f64) -> f64 {
        if [time_boot_s, roll, pitch, yaw, yaw_rate].iter().all(|v| v.is_finite()) {
            self.attitude = Some(Attitude { time_boot_s, roll, pitch, yaw, yaw_rate });
        }
        match (self.config.source, self.offset) {
            (HeadingSource::Magnetometer, Some((offset, _, _))) => wrap_angle(yaw + offset),
            _ => yaw,
        }
    }

    /// A RAW_IMU magnetometer sample (body FRD, any unit) at `time_boot_s`.
    pub fn add_magnetometer(&mut self, time_boot_s: f64, field: [f64; 3]) {
        self.stats.magnetometer_samples += 1;
        let Some(declination) = self.declination() else {
            self.stats.without_declination += 1;
            return;
        };
        let Some(a) = self.attitude.filter(|a| (time_boot_s - a.time_boot_s).abs() <= MAX_ATTITUDE_AGE_S) else {
            self.stats.without_attitude += 1;
            return;
        };
        let accelerometer = self
            .specific_force
            .filter(|(_, t)| (time_boot_s - t).abs() <= MAX_ATTITUDE_AGE_S)
            .and_then(|(f, _)| tilt_of(f));
        let (roll, pitch) = accelerometer.unwrap_or_else(|| {
            self.stats.tilt_from_ahrs += 1;
            (a.roll, a.pitch)
        });
        let Some(magnetic) = tilt_compensated_heading(field, roll, pitch) else {
            self.stats.degenerate += 1;
            return;
        };
        let ahrs_yaw = a.yaw + a.yaw_rate * (time_boot_s - a.time_boot_s);
        let measured = wrap_angle(magnetic + declination - ahrs_yaw);
        let (offset, n, last) = self.offset.unwrap_or((measured, 0, time_boot_s));
        let innovation = wrap_angle(measured - offset);
        if n > 0 && innovation.abs() > self.config.max_innovation_deg.to_radians() {
            self.stats.disturbed += 1;
            let since = *self.disturbed_since.get_or_insert(time_boot_s);
            // Far off for a whole time constant: not a disturbance but a new offset.
            if time_boot_s - since >= self.config.time_constant_s {
                (self.offset, self.disturbed_since) = (None, None);
                self.stats.restarts += 1;
            }
            return;
        }
        self.disturbed_since = None;
        // The mean of the first samples, then a fading memory of the time constant.
        let dt = (time_boot_s - last).clamp(0.0, self.config.time_constant_s);
        let gain = (1.0 / (n + 1) as f64).max(1.0 - (-dt / self.config.time_constant_s.max(1e-3)).exp());
        let offset = wrap_angle(offset + gain * innovation);
        self.offset = Some((offset, n + 1, time_boot_s));
        self.stats.fused += 1;
        self.stats.offset_deg = offset.to_degrees();
    }
}

/// Magnetic heading (radians, NED) of a body-frame field measured at `roll`, `pitch`: the field
/// rotated into the horizontal plane. None when its horizontal part vanishes.
pub fn tilt_compensated_heading(field: [f64; 3], roll: f64, pitch: f64) -> Option<f64> {
    let [mx, my, mz] = field;
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let hx = mx * cp + my * sr * sp + mz * cr * sp;
    let hy = my * cr - mz * sr;
    (hx.hypot(hy) > 1e-9 && hx.is_finite() && hy.is_finite()).then(|| (-hy).atan2(hx))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};
    use proptest::prelude::*;

    /// The body-frame reading of an Earth field (NED, 0.2 north, 0.45 down: about 60 deg of
    /// inclination) for a vehicle at roll, pitch, and magnetic heading `heading`.
    fn reading(roll: f64, pitch: f64, heading: f64) -> [f64; 3] {
        let body_to_ned = Rotation3::from_euler_angles(roll, pitch, heading);
        let b = body_to_ned.inverse() * Vector3::new(0.2, 0.0, 0.45);
        [b.x, b.y, b.z]
    }

    proptest! {
        #[test]
        fn tilt_compensation_recovers_the_heading(roll in -0.6f64..0.6, pitch in -0.6f64..0.6, heading in -3.1f64..3.1) {
            let got = tilt_compensated_heading(reading(roll, pitch, heading), roll, pitch).unwrap();
            prop_assert!(wrap_angle(got - heading).abs() < 1e-9, "{got} {heading}");
        }
    }

    #[test]
    fn the_filter_keeps_the_ahrs_turns_and_the_magnetometer_s_heading() {
        let declination = -12.3f64.to_radians();
        let mut c = CompassHeading::new(HeadingConfig {
            source: HeadingSource::Magnetometer,
            declination_deg: Some(declination.to_degrees()),
            ..Default::default()
        });
        // The truth turns at 2 deg/s; the AHRS is 8 deg off from 30 s on (EKF3 pulled away).
        let truth = |t: f64| wrap_angle(0.5 + 2f64.to_radians() * t);
        let ahrs_error = |t: f64| if t < 30.0 { 0.0 } else { 8f64.to_radians() };
        let mut worst_late = 0.0f64;
        for i in 0..2000 {
            let t = i as f64 * 0.05;
            let ahrs = truth(t) + ahrs_error(t);
            let yaw = c.add_attitude(t, 0.1, -0.05, wrap_angle(ahrs), 2f64.to_radians());
            if i % 5 == 0 {
                // Magnetometer noise of about 2 deg, deterministic.
                let noise = 2f64.to_radians() * ((i as f64 * 0.7).sin());
                c.add_magnetometer(t, reading(0.1, -0.05, truth(t) - declination + noise));
            }
            if t > 30.0 + 5.0 * c.config.time_constant_s {
                worst_late = worst_late.max(wrap_angle(yaw - truth(t)).abs());
            }
            if t < 29.0 && i > 10 {
                assert!(
                    wrap_angle(yaw - truth(t)).abs() < 0.6f64.to_radians(),
                    "{t}: {}",
                    (yaw - truth(t)).to_degrees()
                );
            }
        }
        assert!(worst_late < 0.6f64.to_radians(), "{}", worst_late.to_degrees());
        assert!((c.stats.offset_deg + 8.0).abs() < 0.6, "{:?}", c.stats);
        assert_eq!(c.stats.fused, 400);
    }

    /// The specific force a level-ish vehicle at rest measures: gravity's reaction, body FRD.
    fn specific_force(roll: f64, pitch: f64) -> [f64; 3] {
        let f = Rotation3::from_euler_angles(roll, pitch, 0.0).inverse() * Vector3::new(0.0, 0.0, -9.80665);
        [f.x, f.y, f.z]
    }

    proptest! {
        #[test]
        fn the_accelerometer_gives_the_tilt(roll in -0.6f64..0.6, pitch in -0.6f64..0.6) {
            let (r, p) = tilt_of(specific_force(roll, pitch)).unwrap();
            prop_assert!((r - roll).abs() < 1e-9 && (p - pitch).abs() < 1e-9, "{r} {p}");
        }
    }

    #[test]
    fn the_tilt_comes_from_the_accelerometer_not_from_a_wrong_ahrs_pitch() {
        // At 66 deg of inclination, the AHRS's pitch 1 deg off (EKF3 converging in SITL).
        let field = |heading: f64| {
            let b = Rotation3::from_euler_angles(0.0, 0.0, heading).inverse() * Vector3::new(0.2, 0.0, 0.45);
            [b.x, b.y, b.z]
        };
        let run = |with_imu: bool| {
            let config =
                HeadingConfig { source: HeadingSource::Magnetometer, declination_deg: Some(0.0), ..Default::default() };
            let mut c = CompassHeading::new(config);
            let mut yaw = 0.0;
            for i in 0..400 {
                let t = i as f64 * 0.1;
                if with_imu {
                    c.add_specific_force(t, specific_force(0.0, 0.0));
                }
                yaw = c.add_attitude(t, 0.0, -1f64.to_radians(), 0.8, 0.0);
                c.add_magnetometer(t, field(0.8));
            }
            (yaw, c.stats)
        };
        let (yaw, stats) = run(true);
        assert!((yaw - 0.8).abs() < 1e-6 && stats.tilt_from_ahrs == 0, "{} {stats:?}", yaw.to_degrees());
        let (yaw, stats) = run(false);
        assert!(wrap_angle(yaw - 0.8).abs().to_degrees() > 1.0 && stats.tilt_from_ahrs == 400, "{}", yaw.to_degrees());
    }

    #[test]
    fn without_a_declination_nothing_changes_until_the_autopilot_gives_one() {
        let mut c = CompassHeading::new(HeadingConfig { source: HeadingSource::Magnetometer, ..Default::default() });
        c.add_attitude(1.0, 0.0, 0.0, 0.3, 0.0);
        c.add_magnetometer(1.0, reading(0.0, 0.0, 0.0));
        assert_eq!(c.add_attitude(1.1, 0.0, 0.0, 0.3, 0.0), 0.3);
        assert_eq!(c.stats.without_declination, 1);
        c.set_autopilot_declination(0.1);
        c.add_magnetometer(1.1, reading(0.0, 0.0, 0.0));
        assert!((c.add_attitude(1.2, 0.0, 0.0, 0.3, 0.0) - 0.1).abs() < 1e-9);
        // A reading 90 deg off (a disturbance) is skipped; one without an attitude near it too.
        c.add_magnetometer(1.2, reading(0.0, 0.0, 1.6));
        c.add_magnetometer(5.0, reading(0.0, 0.0, 0.0));
        assert_eq!((c.stats.disturbed, c.stats.without_attitude, c.stats.fused), (1, 1, 1));
        // Far off for a whole time constant (the AHRS's yaw was reset): the filter starts again.
        for i in 0..=210 {
            let t = 10.0 + i as f64 * 0.1;
            c.add_attitude(t, 0.0, 0.0, 0.3, 0.0);
            c.add_magnetometer(t, reading(0.0, 0.0, 1.6));
        }
        assert_eq!(c.stats.restarts, 1, "{:?}", c.stats);
        assert!((c.add_attitude(31.1, 0.0, 0.0, 0.3, 0.0) - 1.7).abs() < 1e-6, "{:?}", c.stats);
        // The AHRS source ignores the magnetometer.
        let mut a = CompassHeading::new(HeadingConfig { declination_deg: Some(0.0), ..Default::default() });
        a.add_attitude(1.0, 0.0, 0.0, 0.3, 0.0);
        a.add_magnetometer(1.0, reading(0.0, 0.0, 0.0));
        assert_eq!(a.add_attitude(1.1, 0.0, 0.0, 0.3, 0.0), 0.3);
    }
}
