//! The SLAM's headings: the absolute one (the AHRS yaw as it comes, or the integrated yaw held to
//! the magnetometer's own heading by a complementary filter) and the one it dead-reckons with.
//!
//! Why the magnetometer: when EKF3 fuses the companion's positions and velocities (external
//! navigation), its yaw is no longer independent of ours. In ArduSub SITL it swung up to 9 deg
//! off the truth while arming and diving and wandered by 10 deg over a route, and a companion
//! that dead-reckons with it follows it. The magnetometer (RAW_IMU, tilt-compensated with the
//! gravity's direction, plus the site's declination) is a compass EKF3 has not touched. It is
//! noisy from sample to sample, so it only sets the slow part: the heading is RAW_IMU's gyro
//! integrated about the vertical plus an offset that follows (magnetometer heading - integrated
//! yaw) with a time constant of tens of seconds. The gyro keeps the turns; the magnetometer
//! keeps the heading. Neither ATTITUDE's yaw nor its yaw rate is used while the gyro is there:
//! EKF3's yaw, pulled by our own positions, wanders on the filter's time scale (in SITL +7 deg
//! 10 s after arming, -2 deg at 70 s), and its bias-corrected yaw rate, integrated, ran 5-12 deg
//! off the truth in the 15 s after arming while EKF3 realigned its yaw, against 0.5 deg for the
//! raw gyro over a minute. Without gyro samples ATTITUDE's yaw increments stand in.
//!
//! The tilt comes from the accelerometer (RAW_IMU's specific force, smoothed: at an ROV's
//! accelerations it points along gravity to a fraction of a degree), not from the AHRS. In SITL
//! EKF3's pitch sat 1 deg off for the first 90 s of flight, and at an inclination of 66 deg
//! that turned the magnetometer's heading by 2-4 deg; with the accelerometer's tilt it was
//! within 0.2 deg (docs/results.md). Without IMU samples the AHRS's roll and pitch stand in.
//!
//! Dead reckoning turns the DVL's velocities with the integrated rates alone, whatever the
//! source: from one keyframe to the next the gyro is good to hundredths of a degree, where an
//! AHRS or compass heading carries its slow error (magnetic disturbances near steel, 1 deg and
//! more) into every step. The absolute heading goes to the graph as a factor on its own, with
//! that slow error as a bias the overhead-image factors calibrate.

use crate::autopilot::{ImuSample, RawImuSample};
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
    /// The absolute heading is known once its source has been steady this long, seconds: the
    /// AHRS without a yaw step, the magnetometer filter fusing (at least
    /// [`MIN_MAGNETOMETER_SAMPLES`]). Until then dead reckoning does not start and no estimate
    /// goes out.
    pub settle_s: f64,
    /// An ATTITUDE yaw change this far (degrees) beyond what its own yaw rate explains is EKF3
    /// aligning or resetting its yaw, not a turn. In ArduSub SITL the first ATTITUDE samples
    /// read yaw 0 for 80 ms, then 51 deg (the vehicle's heading) at once.
    pub max_ahrs_step_deg: f64,
}

impl Default for HeadingConfig {
    fn default() -> Self {
        Self {
            source: HeadingSource::Ahrs,
            declination_deg: None,
            time_constant_s: 20.0,
            max_innovation_deg: 30.0,
            tilt_smoothing_s: 1.0,
            settle_s: 1.0,
            max_ahrs_step_deg: 5.0,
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
    /// ATTITUDE yaw steps that its yaw rate did not explain (EKF3 aligning or resetting its yaw).
    pub ahrs_steps: u64,
    /// Autopilot seconds from the first ATTITUDE sample to the first known heading.
    pub known_after_s: Option<f64>,
    /// How far (degrees) the filtered magnetometer heading was from the AHRS yaw at the last
    /// fused sample (the heading dead-reckoned with only with `source = "magnetometer"`).
    pub offset_deg: f64,
    /// The gyro's bias about the vertical that the magnetometer sees, deg/s.
    pub drift_deg_s: f64,
}

/// The heading at one ATTITUDE sample, for its two uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Heading {
    /// What dead reckoning turns the DVL's velocities with: the rates integrated (an IMU's gyro
    /// where one streams fast enough, else ATTITUDE's yaw increments), started at the absolute
    /// heading when it was first known. Smooth from step to step; its slow drift is the graph's
    /// to take out.
    pub dead_reckoning: f64,
    /// Against north, for the graph's heading factor: ATTITUDE's yaw, or with
    /// `source = "magnetometer"` the integrated yaw held to the magnetometer. None while the
    /// source is not known ([`HeadingStatus`]): the gyro alone carries the heading then.
    pub absolute: Option<f64>,
}

/// Whether the absolute heading is known, and if not, what it waits for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum HeadingStatus {
    /// No ATTITUDE sample yet.
    NoAttitude,
    /// The AHRS's yaw stepped (EKF3 aligning or resetting its yaw) less than `settle_s` ago.
    AhrsSettling,
    /// The magnetometer waits for the site's declination (COMPASS_DEC or the configuration's).
    NoDeclination,
    /// The magnetometer filter has fused for less than `settle_s`: at the start, or after it
    /// restarted.
    MagnetometerSettling,
    Known,
}

impl HeadingStatus {
    /// For the pilot: what the heading waits for.
    pub fn describe(self) -> &'static str {
        match self {
            Self::NoAttitude => "no ATTITUDE from the autopilot yet",
            Self::AhrsSettling => "the AHRS's yaw is settling (EKF3 aligning its yaw)",
            Self::NoDeclination => "no magnetic declination yet (COMPASS_DEC or [slam.heading] declination_deg)",
            Self::MagnetometerSettling => "the magnetometer heading is settling",
            Self::Known => "heading known",
        }
    }
}

/// The magnetometer filter's heading is known only once it has averaged this many samples.
pub const MIN_MAGNETOMETER_SAMPLES: u64 = 5;

/// Which message a gyro sample came in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum GyroStream {
    RawImu,
    ScaledImu2,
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

/// Longest gap between gyro samples over which the rate is integrated; across a longer one
/// ATTITUDE's yaw increments stand in. The companion asks for RAW_IMU at 10 Hz; the real tlog's
/// 2 Hz aliases a vehicle rolling in waves (integrated, the loop read 0.18 deg/s of drift).
const MAX_INTEGRATION_STEP_S: f64 = 0.2;

/// The heading integrated from the rates, at its last sample.
#[derive(Debug, Clone, Copy)]
struct Integrated {
    yaw: f64,
    time_boot_s: f64,
    /// About the vertical, rad/s.
    rate: f64,
}

impl Integrated {
    fn at(&self, time_boot_s: f64) -> f64 {
        let ahead = (time_boot_s - self.time_boot_s).clamp(-MAX_INTEGRATION_STEP_S, MAX_INTEGRATION_STEP_S);
        self.yaw + self.rate * ahead
    }
}

/// The magnetometer heading minus the integrated one: it drifts as the gyro's bias integrates.
#[derive(Debug, Clone, Copy)]
struct Offset {
    value: f64,
    /// rad/s: the gyro's bias about the vertical, as the magnetometer sees it.
    drift: f64,
    /// Samples fused so far, the boot time of the first and of the last.
    fused: u64,
    since: f64,
    time_boot_s: f64,
}

impl Offset {
    fn at(&self, time_boot_s: f64, horizon_s: f64) -> f64 {
        self.value + self.drift * (time_boot_s - self.time_boot_s).clamp(0.0, horizon_s)
    }
}

/// The largest gyro bias the offset's drift is let to follow, rad/s (0.2 deg/s: an ArduSub IMU's
/// calibrated gyro drifts by hundredths).
const MAX_DRIFT: f64 = 0.2 * std::f64::consts::PI / 180.0;

/// Whether an IMU message carries a gyro. A vehicle without a second IMU sends SCALED_IMU2 with
/// its accelerometer and gyro all zero (the real tlog's); a gyro of exact zeros beside a real
/// specific force is a perfect IMU at rest (ArduSub SITL's before arming), and dropping it let
/// EKF3's yaw, pulled by our own estimates, stand in as 2 deg of turn while the vehicle sat still.
fn is_filled(accel: [f64; 3], gyro: [f64; 3]) -> bool {
    accel != [0.0; 3] || gyro != [0.0; 3]
}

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
    /// Seeded with the AHRS yaw; the offset absorbs where it starts.
    integrated: Option<Integrated>,
    /// Boot time of the last gyro sample integrated, whether it came within an integration step
    /// of the one before (the stream is fast enough to integrate), and its stream: one stream is
    /// integrated at a time, the other only stands in when it stops.
    last_gyro: Option<(f64, bool, GyroStream)>,
    /// Dead reckoning's heading minus the integrated yaw, fixed when the heading is first known:
    /// dead reckoning starts there.
    dead_reckoning_start: Option<f64>,
    /// Since when the AHRS's yaw has had no step (its first sample or its last step), and its
    /// yaw minus the integrated yaw then: where dead reckoning starts with the AHRS source.
    ahrs_steady_since: Option<f64>,
    ahrs_start: f64,
    /// The integrated yaw at the last ATTITUDE sample.
    last_integrated: Option<f64>,
    /// The first ATTITUDE sample's boot time.
    first_attitude_s: Option<f64>,
    status: HeadingStatus,
    /// The smoothed specific force and its boot time.
    specific_force: Option<([f64; 3], f64)>,
    offset: Option<Offset>,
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
            integrated: None,
            last_gyro: None,
            dead_reckoning_start: None,
            ahrs_steady_since: None,
            ahrs_start: 0.0,
            last_integrated: None,
            first_attitude_s: None,
            status: HeadingStatus::NoAttitude,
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

    /// A RAW_IMU sample: its specific force, its gyro and its magnetometer, in that order.
    pub fn add_raw_imu(&mut self, m: &RawImuSample) {
        self.add_specific_force(m.time_boot_s, m.accel);
        if is_filled(m.accel, m.gyro) {
            self.add_gyro(m.time_boot_s, m.gyro, GyroStream::RawImu);
        }
        self.add_magnetometer(m.time_boot_s, m.field);
    }

    /// A SCALED_IMU2 sample (the second IMU): its specific force and its gyro.
    pub fn add_imu(&mut self, m: &ImuSample) {
        self.add_specific_force(m.time_boot_s, m.accel);
        if is_filled(m.accel, m.gyro) {
            self.add_gyro(m.time_boot_s, m.gyro, GyroStream::ScaledImu2);
        }
    }

    /// Body FRD rates, rad/s: integrated about the vertical, tilted by the accelerometer's roll
    /// and pitch (the AHRS's without it).
    fn add_gyro(&mut self, time_boot_s: f64, gyro: [f64; 3], stream: GyroStream) {
        if !(time_boot_s.is_finite() && gyro.iter().all(|v| v.is_finite())) {
            return;
        }
        // Two IMUs' samples interleaved would integrate each one's bias by turns.
        if self.last_gyro.is_some_and(|(_, _, s)| s != stream) && self.gyro_live(time_boot_s) {
            return;
        }
        let Some((roll, pitch, _)) = self.tilt(time_boot_s) else { return };
        let rate = (gyro[1] * roll.sin() + gyro[2] * roll.cos()) / pitch.cos().max(0.1);
        let within = self.last_gyro.is_some_and(|(g, ..)| (time_boot_s - g).abs() <= MAX_INTEGRATION_STEP_S);
        self.integrated = Some(match self.integrated {
            None => Integrated { yaw: self.attitude.map_or(0.0, |a| a.yaw), time_boot_s, rate },
            Some(i) if time_boot_s <= i.time_boot_s => i,
            Some(i) if within => {
                let dt = time_boot_s - i.time_boot_s;
                Integrated { yaw: wrap_angle(i.yaw + 0.5 * (i.rate + rate) * dt), time_boot_s, rate }
            }
            // Since the last gyro sample, ATTITUDE's increments carried it.
            Some(i) => Integrated { yaw: i.at(time_boot_s), time_boot_s, rate },
        });
        self.last_gyro = Some((time_boot_s, within, stream));
    }

    /// The gyro, not the AHRS, carries the heading at `time_boot_s`.
    fn gyro_live(&self, time_boot_s: f64) -> bool {
        self.last_gyro.is_some_and(|(g, fast, _)| fast && (time_boot_s - g).abs() <= MAX_INTEGRATION_STEP_S)
    }

    /// Roll and pitch at `time_boot_s`: the accelerometer's, else (true with them) the AHRS's.
    fn tilt(&self, time_boot_s: f64) -> Option<(f64, f64, bool)> {
        let fresh = |t: f64| (time_boot_s - t).abs() <= MAX_ATTITUDE_AGE_S;
        let accelerometer = self.specific_force.filter(|(_, t)| fresh(*t)).and_then(|(f, _)| tilt_of(f));
        accelerometer.map(|(r, p)| (r, p, false)).or_else(|| {
            let a = self.attitude.filter(|a| fresh(a.time_boot_s))?;
            Some((a.roll, a.pitch, true))
        })
    }

    /// Whether the absolute heading is known at the last ATTITUDE sample.
    pub fn status(&self) -> HeadingStatus {
        self.status
    }

    /// An ATTITUDE sample (`yaw_rate`: ATTITUDE's yawspeed); returns the heading to dead-reckon
    /// with and the absolute one, or None before the absolute heading was first known (there is
    /// nothing to dead-reckon with yet).
    pub fn add_attitude(
        &mut self,
        time_boot_s: f64,
        roll: f64,
        pitch: f64,
        yaw: f64,
        yaw_rate: f64,
    ) -> Option<Heading> {
        if ![time_boot_s, roll, pitch, yaw, yaw_rate].iter().all(|v| v.is_finite()) {
            // Passed on as not finite, for dead reckoning to count and report.
            return self.dead_reckoning_start.map(|_| Heading { dead_reckoning: f64::NAN, absolute: None });
        }
        let previous = self.attitude.filter(|a| a.time_boot_s < time_boot_s);
        // The yaw's change beyond what the mean yaw rate explains: a step is EKF3 (re)aligning
        // its yaw, which neither dead reckoning nor the heading factors may take as a turn.
        let explained = previous.map(|a| 0.5 * (a.yaw_rate + yaw_rate) * (time_boot_s - a.time_boot_s));
        let stepped = previous
            .zip(explained)
            .is_some_and(|(a, e)| wrap_angle(yaw - a.yaw - e).abs() > self.config.max_ahrs_step_deg.to_radians());
        if stepped {
            self.stats.ahrs_steps += 1;
        }
        let restarted = stepped || self.ahrs_steady_since.is_none();
        if restarted {
            self.ahrs_steady_since = Some(time_boot_s);
        }
        self.first_attitude_s.get_or_insert(time_boot_s);
        if !self.gyro_live(time_boot_s) {
            self.integrated = Some(match (self.integrated, previous) {
                (Some(i), Some(a)) => {
                    // Only the part of the increment after the integrated yaw's own time: a
                    // gyro sample inside the interval has carried it that far.
                    let share = ((time_boot_s - i.time_boot_s) / (time_boot_s - a.time_boot_s)).clamp(0.0, 1.0);
                    let increment = if stepped { explained.unwrap_or(0.0) } else { wrap_angle(yaw - a.yaw) };
                    Integrated {
                        yaw: wrap_angle(i.yaw + share * increment),
                        time_boot_s: time_boot_s.max(i.time_boot_s),
                        rate: yaw_rate,
                    }
                }
                (Some(i), None) => i,
                (None, _) => Integrated { yaw, time_boot_s, rate: yaw_rate },
            });
        }
        self.attitude = Some(Attitude { time_boot_s, roll, pitch, yaw, yaw_rate });
        self.status = self.status_at(time_boot_s);
        let absolute = match (self.status, self.config.source, self.offset, self.integrated) {
            (HeadingStatus::Known, HeadingSource::Magnetometer, Some(o), Some(i)) => {
                Some(wrap_angle(i.at(time_boot_s) + o.at(time_boot_s, self.config.time_constant_s)))
            }
            (HeadingStatus::Known, HeadingSource::Ahrs, ..) => Some(yaw),
            _ => None,
        };
        let integrated = self.integrated.map_or(yaw, |i| i.at(time_boot_s));
        self.last_integrated = Some(integrated);
        if restarted {
            self.ahrs_start = wrap_angle(yaw - integrated);
        }
        let start = match (self.dead_reckoning_start, absolute) {
            (Some(start), _) => start,
            (None, Some(absolute)) => {
                self.stats.known_after_s = self.first_attitude_s.map(|f| time_boot_s - f);
                // From where the source has been steady: what arrived since can be dead-reckoned.
                let start = match self.config.source {
                    HeadingSource::Ahrs => self.ahrs_start,
                    HeadingSource::Magnetometer => wrap_angle(absolute - integrated),
                };
                *self.dead_reckoning_start.insert(start)
            }
            (None, None) => return None,
        };
        Some(Heading { dead_reckoning: wrap_angle(integrated + start), absolute })
    }

    /// Whether dead reckoning has started: the heading was known once.
    pub fn has_started(&self) -> bool {
        self.dead_reckoning_start.is_some()
    }

    /// The integrated yaw at the last ATTITUDE sample: continuous through the settling (a step
    /// is no turn), so that what arrived before the heading was known can be dead-reckoned once
    /// it is ([`CompassHeading::settled_heading`]).
    pub fn integrated_yaw(&self) -> Option<f64> {
        self.last_integrated
    }

    /// Once the heading is known, the heading of an earlier ATTITUDE sample (`time_boot_s`, its
    /// integrated yaw and its AHRS yaw): dead reckoning's from the start fixed since, and the
    /// absolute one where the source was already steady then (the AHRS since its last step, the
    /// magnetometer filter since it started, at its offset now).
    pub fn settled_heading(&self, time_boot_s: f64, integrated: f64, ahrs_yaw: f64) -> Option<Heading> {
        let start = self.dead_reckoning_start?;
        let absolute = match self.config.source {
            HeadingSource::Ahrs => self.ahrs_steady_since.filter(|&s| time_boot_s >= s).map(|_| ahrs_yaw),
            HeadingSource::Magnetometer => {
                self.offset.filter(|o| time_boot_s >= o.since).map(|o| wrap_angle(integrated + o.value))
            }
        };
        Some(Heading { dead_reckoning: wrap_angle(integrated + start), absolute })
    }

    fn status_at(&self, time_boot_s: f64) -> HeadingStatus {
        let settled = |since: f64| time_boot_s - since >= self.config.settle_s;
        match self.config.source {
            HeadingSource::Ahrs => match self.ahrs_steady_since {
                None => HeadingStatus::NoAttitude,
                Some(since) if settled(since) => HeadingStatus::Known,
                Some(_) => HeadingStatus::AhrsSettling,
            },
            HeadingSource::Magnetometer => match self.offset {
                _ if self.declination().is_none() => HeadingStatus::NoDeclination,
                Some(o) if o.fused >= MIN_MAGNETOMETER_SAMPLES && settled(o.since) => HeadingStatus::Known,
                _ => HeadingStatus::MagnetometerSettling,
            },
        }
    }

    /// A RAW_IMU magnetometer sample (body FRD, any unit) at `time_boot_s`.
    pub fn add_magnetometer(&mut self, time_boot_s: f64, field: [f64; 3]) {
        self.stats.magnetometer_samples += 1;
        let Some(declination) = self.declination() else {
            self.stats.without_declination += 1;
            return;
        };
        let (Some(a), Some(i)) =
            (self.attitude.filter(|a| (time_boot_s - a.time_boot_s).abs() <= MAX_ATTITUDE_AGE_S), self.integrated)
        else {
            self.stats.without_attitude += 1;
            return;
        };
        let Some((roll, pitch, from_ahrs)) = self.tilt(time_boot_s) else { return };
        self.stats.tilt_from_ahrs += from_ahrs as u64;
        let Some(magnetic) = tilt_compensated_heading(field, roll, pitch) else {
            self.stats.degenerate += 1;
            return;
        };
        let integrated = i.at(time_boot_s);
        let measured = wrap_angle(magnetic + declination - integrated);
        let tau = self.config.time_constant_s.max(1e-3);
        let o =
            self.offset.unwrap_or(Offset { value: measured, drift: 0.0, fused: 0, since: time_boot_s, time_boot_s });
        let predicted = o.at(time_boot_s, tau);
        let innovation = wrap_angle(measured - predicted);
        let n = o.fused;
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
        // The mean of the first samples, then a fading memory of the time constant; the drift
        // is the integral term of the loop (PI: s^2 + s/tau + 1/(2 tau^2), damping 0.7), once
        // the first time constant has passed (before, the mean is still settling).
        let dt = (time_boot_s - o.time_boot_s).clamp(0.0, tau);
        let gain = (1.0 / (n + 1) as f64).max(1.0 - (-dt / tau).exp());
        // Only the gyro has a bias to learn: the AHRS's increments, standing in, are already held
        // to a compass, and what the loop would learn from them is the magnetometer's noise.
        let settled = time_boot_s - o.since >= tau;
        let drift = match (self.gyro_live(time_boot_s), settled && dt > 0.0) {
            (false, _) => 0.0,
            (true, true) => (o.drift + innovation * dt / (2.0 * tau * tau)).clamp(-MAX_DRIFT, MAX_DRIFT),
            (true, false) => o.drift,
        };
        let value = wrap_angle(predicted + gain * innovation);
        self.offset = Some(Offset { value, drift, fused: n + 1, since: o.since, time_boot_s });
        self.stats.fused += 1;
        self.stats.drift_deg_s = drift.to_degrees();
        let ahrs_yaw = a.yaw + a.yaw_rate * (time_boot_s - a.time_boot_s);
        self.stats.offset_deg = wrap_angle(integrated + value - ahrs_yaw).to_degrees();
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
    fn the_heading_keeps_the_gyro_s_turns_and_the_magnetometer_s_heading_not_the_ahrs_s_wander() {
        let declination = -12.3f64.to_radians();
        let mut c = CompassHeading::new(HeadingConfig {
            source: HeadingSource::Magnetometer,
            declination_deg: Some(declination.to_degrees()),
            ..Default::default()
        });
        // The truth turns at 2 deg/s at a roll of 0.1 and a pitch of -0.05 rad. The AHRS's yaw
        // wanders by 6 deg over a minute (EKF3 pulled by external navigation) and steps by 8 deg
        // at 30 s (a yaw reset); its yaw rate is 0.5 deg/s off (a bias estimate gone wrong).
        let (roll, pitch, rate) = (0.1f64, -0.05f64, 2f64.to_radians());
        let truth = |t: f64| wrap_angle(0.5 + rate * t);
        let ahrs_error = |t: f64| {
            6f64.to_radians() * (t * std::f64::consts::TAU / 60.0).sin()
                + if t < 30.0 { 0.0 } else { 8f64.to_radians() }
        };
        // The body rates of that turn, the gyro 0.05 deg/s off about the vertical: the offset's
        // drift takes it up within a few time constants (without, the heading would lag by
        // 0.05 deg/s x 20 s = 1 deg for good).
        let bias = 0.05f64.to_radians();
        let gyro = [-rate * pitch.sin(), rate * roll.sin() * pitch.cos(), (rate + bias) * roll.cos() * pitch.cos()];
        let (mut worst, mut worst_late) = (0.0f64, 0.0f64);
        for i in 0..4000 {
            let t = i as f64 * 0.05;
            let ahrs = truth(t) + ahrs_error(t);
            let yaw =
                c.add_attitude(t, roll, pitch, wrap_angle(ahrs), rate + 0.5f64.to_radians()).and_then(|h| h.absolute);
            // Known once the filter has fused for the settling second, not before.
            assert_eq!(yaw.is_some(), t >= 1.0, "{t}");
            if i % 2 == 0 {
                // Magnetometer noise of about 2 deg, deterministic.
                let noise = 2f64.to_radians() * ((i as f64 * 0.7).sin());
                c.add_raw_imu(&RawImuSample {
                    time_boot_s: t,
                    accel: specific_force(roll, pitch),
                    gyro,
                    field: reading(roll, pitch, truth(t) - declination + noise),
                });
            }
            let Some(yaw) = yaw else { continue };
            let error = wrap_angle(yaw - truth(t)).abs();
            if i > 10 {
                worst = worst.max(error);
            }
            if t > 120.0 {
                worst_late = worst_late.max(error);
            }
        }
        assert!(
            worst < 1f64.to_radians() && worst_late < 0.2f64.to_radians(),
            "{} {}",
            worst.to_degrees(),
            worst_late.to_degrees()
        );
        assert!((c.stats.drift_deg_s + 0.05).abs() < 0.02, "{:?}", c.stats);
        // What the heading and the AHRS differ by at the end: the AHRS's error.
        let end = ahrs_error(3998.0 * 0.05).to_degrees();
        assert!((c.stats.offset_deg + end).abs() < 0.6, "{} {:?}", end, c.stats);
        assert_eq!((c.stats.fused, c.stats.tilt_from_ahrs), (2000, 0));
    }

    #[test]
    fn without_gyro_samples_the_ahrs_yaw_carries_the_turns() {
        let mut c = CompassHeading::new(HeadingConfig {
            source: HeadingSource::Magnetometer,
            declination_deg: Some(0.0),
            settle_s: 0.0,
            ..Default::default()
        });
        for i in 0..MIN_MAGNETOMETER_SAMPLES {
            let t = i as f64 * 0.01;
            c.add_attitude(t, 0.0, 0.0, 0.2, 0.0);
            c.add_magnetometer(t, reading(0.0, 0.0, 0.3));
        }
        // The AHRS turns by 0.1 rad with a yaw rate that says nothing (zero); the offset of 0.1 stays.
        c.add_attitude(0.1, 0.0, 0.0, 0.25, 0.0);
        let yaw = c.add_attitude(0.2, 0.0, 0.0, 0.3, 0.0).and_then(|h| h.absolute).unwrap();
        assert!((yaw - 0.4).abs() < 1e-9, "{yaw}");
        // An IMU message left at zero is no gyro.
        c.add_raw_imu(&RawImuSample {
            time_boot_s: 0.25,
            accel: [0.0; 3],
            gyro: [0.0; 3],
            field: reading(0.0, 0.0, 0.4),
        });
        let yaw = c.add_attitude(0.3, 0.0, 0.0, 0.35, 0.0).and_then(|h| h.absolute).unwrap();
        assert!((yaw - 0.45).abs() < 1e-3, "{:?}", c.stats);
    }

    /// ArduSub SITL's first ATTITUDE samples: yaw 0 for 80 ms, then the vehicle's 51 deg at once
    /// (EKF3 aligning its yaw). No heading until the AHRS has been steady for the settling time,
    /// and the step is no turn: dead reckoning starts at 51 deg and stays there.
    #[test]
    fn an_ahrs_aligning_its_yaw_is_no_turn_and_no_heading_until_it_settles() {
        let mut c = CompassHeading::new(HeadingConfig::default());
        let home = 51f64.to_radians();
        let level = [0.0, 0.0, -9.80665];
        for i in 0..100 {
            let t = 1.765 + i as f64 * 0.04;
            let yaw = if i < 3 { 0.0 } else { home };
            if i % 2 == 1 {
                c.add_imu(&ImuSample { time_boot_s: t - 0.02, accel: level, gyro: [0.0, 0.0, 1e-4] });
            }
            let h = c.add_attitude(t, 0.0003, 0.0002, yaw, 0.0);
            let settled = t - (1.765 + 3.0 * 0.04) >= 1.0 - 1e-9;
            assert_eq!(h.is_some(), settled, "{t}: {h:?} {:?}", c.status());
            if let Some(h) = h {
                assert!(wrap_angle(h.dead_reckoning - home).abs() < 0.1f64.to_radians(), "{h:?}");
                assert_eq!(h.absolute, Some(home));
            }
        }
        assert_eq!(c.stats.ahrs_steps, 1);
        assert_eq!(c.status(), HeadingStatus::Known);
        assert!((c.stats.known_after_s.unwrap() - 1.12).abs() < 1e-9, "{:?}", c.stats);
        // A later step (a yaw reset) takes the absolute heading away for the settling time; dead
        // reckoning goes on with the gyro.
        let t = 1.765 + 100.0 * 0.04;
        let h = c.add_attitude(t, 0.0, 0.0, home + 0.3, 0.0).unwrap();
        assert_eq!((h.absolute, c.status()), (None, HeadingStatus::AhrsSettling));
        assert!(wrap_angle(h.dead_reckoning - home).abs() < 0.1f64.to_radians(), "{h:?}");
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
            let mut yaw = 0.0f64;
            for i in 0..400 {
                let t = i as f64 * 0.1;
                if with_imu {
                    c.add_specific_force(t, specific_force(0.0, 0.0));
                }
                yaw = c.add_attitude(t, 0.0, -1f64.to_radians(), 0.8, 0.0).and_then(|h| h.absolute).unwrap_or(f64::NAN);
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
    fn without_a_declination_the_heading_is_not_known_until_the_autopilot_gives_one() {
        let config = HeadingConfig { source: HeadingSource::Magnetometer, settle_s: 0.0, ..Default::default() };
        let mut c = CompassHeading::new(config);
        assert_eq!(c.add_attitude(1.0, 0.0, 0.0, 0.3, 0.0), None);
        c.add_magnetometer(1.0, reading(0.0, 0.0, 0.0));
        assert_eq!(c.add_attitude(1.1, 0.0, 0.0, 0.3, 0.0), None);
        assert_eq!((c.stats.without_declination, c.status()), (1, HeadingStatus::NoDeclination));
        c.set_autopilot_declination(0.1);
        // Known once the filter has averaged its first samples.
        for i in 0..MIN_MAGNETOMETER_SAMPLES {
            let t = 1.1 + i as f64 * 0.01;
            c.add_magnetometer(t, reading(0.0, 0.0, 0.0));
            let known = c.add_attitude(t + 0.005, 0.0, 0.0, 0.3, 0.0).is_some();
            assert_eq!(known, i + 1 >= MIN_MAGNETOMETER_SAMPLES, "{i} {:?}", c.status());
        }
        let h = c.add_attitude(1.2, 0.0, 0.0, 0.3, 0.0).unwrap();
        assert!((h.absolute.unwrap() - 0.1).abs() < 1e-9 && (h.dead_reckoning - 0.1).abs() < 1e-9, "{h:?}");
        // A reading 90 deg off (a disturbance) is skipped; one without an attitude near it too.
        c.add_magnetometer(1.2, reading(0.0, 0.0, 1.6));
        c.add_magnetometer(5.0, reading(0.0, 0.0, 0.0));
        assert_eq!((c.stats.disturbed, c.stats.without_attitude, c.stats.fused), (1, 1, MIN_MAGNETOMETER_SAMPLES));
        // Far off for a whole time constant (the AHRS's yaw was reset): the filter starts again,
        // and until it has settled the absolute heading is not known; dead reckoning goes on.
        let mut unknown = 0;
        for i in 0..=210 {
            let t = 10.0 + i as f64 * 0.1;
            let h = c.add_attitude(t, 0.0, 0.0, 0.3, 0.0).unwrap();
            assert!((h.dead_reckoning - 0.1).abs() < 1e-9, "{h:?}");
            unknown += h.absolute.is_none() as usize;
            c.add_magnetometer(t, reading(0.0, 0.0, 1.6));
        }
        assert_eq!((c.stats.restarts, unknown), (1, MIN_MAGNETOMETER_SAMPLES as usize), "{:?}", c.stats);
        let h = c.add_attitude(31.1, 0.0, 0.0, 0.3, 0.0).unwrap();
        assert!((h.absolute.unwrap() - 1.7).abs() < 1e-6, "{:?}", c.stats);
        // The AHRS source ignores the magnetometer.
        let mut a =
            CompassHeading::new(HeadingConfig { declination_deg: Some(0.0), settle_s: 0.0, ..Default::default() });
        a.add_attitude(1.0, 0.0, 0.0, 0.3, 0.0);
        a.add_magnetometer(1.0, reading(0.0, 0.0, 0.0));
        assert_eq!(a.add_attitude(1.1, 0.0, 0.0, 0.3, 0.0).and_then(|h| h.absolute), Some(0.3));
    }

    #[test]
    fn dead_reckoning_turns_with_the_gyro_not_with_the_ahrs_s_slow_error() {
        // The AHRS heading carries a slow error (1.5 deg, rising over a minute); SCALED_IMU2's
        // gyro the truth's turns. Dead reckoning starts at the AHRS heading and follows the
        // gyro; the absolute heading stays the AHRS's. From 30 s RAW_IMU streams too, its gyro
        // 0.1 deg/s off: one stream is integrated at a time, so it stands in only once
        // SCALED_IMU2 stops (at 45 s).
        let mut c = CompassHeading::new(HeadingConfig { settle_s: 0.0, ..Default::default() });
        let rate = 1f64.to_radians();
        let truth = |t: f64| 0.4 + rate * t;
        let ahrs_error = |t: f64| 1.5f64.to_radians() * (t / 60.0).min(1.0);
        let level = [0.0, 0.0, -9.80665];
        let mut last = c.add_attitude(0.0, 0.0, 0.0, truth(0.0), rate).unwrap();
        assert_eq!(Some(last.dead_reckoning), last.absolute);
        for i in 1..=1200 {
            let t = i as f64 * 0.05;
            if t > 30.0 {
                let gyro = [0.0, 0.0, rate + 0.1f64.to_radians()];
                c.add_raw_imu(&RawImuSample { time_boot_s: t, accel: level, gyro, field: [0.0; 3] });
            }
            if t <= 45.0 {
                c.add_imu(&ImuSample { time_boot_s: t, accel: level, gyro: [0.0, 0.0, rate] });
            }
            last = c.add_attitude(t, 0.0, 0.0, wrap_angle(truth(t) + ahrs_error(t)), rate).unwrap();
            assert!((last.absolute.unwrap() - wrap_angle(truth(t) + ahrs_error(t))).abs() < 1e-12);
            if t <= 45.0 {
                assert!(wrap_angle(last.dead_reckoning - truth(t)).abs() < 1e-9, "{t}: {last:?}");
            }
        }
        // The last 15 s on RAW_IMU's gyro: 1.5 deg, against the AHRS's error of 1.5 deg kept out.
        let drift = wrap_angle(last.dead_reckoning - truth(60.0)).to_degrees();
        assert!((drift - 1.5).abs() < 0.2, "{drift}");
    }
}
