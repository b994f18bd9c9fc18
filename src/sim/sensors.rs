//! Sensor models with the paper's noise levels by default: DVL body velocity (sigma 0.1 m/s,
//! 5 Hz, dropouts when the bottom is out of range and in random bursts), AHRS attitude and
//! rates (heading sigma 1 deg, optional gyro bias), and the Bar30 depth sensor.

use super::vehicle::VehicleState;
use crate::autopilot::{AttitudeSample, DvlSample, ImuSample, PressureSample, TelemetrySample};
use crate::geometry::Point2;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// Rates and noise of every simulated sensor. Defaults: the paper's simulated sensors and a
/// BlueROV2 with a Water Linked A50 and a Bar30.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorModel {
    pub dvl_rate_hz: f64,
    /// White noise on each body velocity component, m/s.
    pub dvl_velocity_sigma: f64,
    /// Altitude range in which the DVL keeps bottom lock, metres.
    pub dvl_min_altitude_m: f64,
    pub dvl_max_altitude_m: f64,
    /// Chance per report that a dropout burst starts, and its length range in seconds.
    pub dvl_dropout_probability: f64,
    pub dvl_dropout_seconds: [f64; 2],
    /// DVL position on the vehicle (FRD, metres): its lever arm.
    pub dvl_offset_m: [f64; 3],
    pub attitude_rate_hz: f64,
    /// Slowly varying heading error (magnetic disturbances, soft iron near steel hulls):
    /// a first-order Gauss-Markov process with this stationary sigma (degrees) and correlation
    /// time (seconds). This is the part of the AHRS error that dead reckoning cannot average out.
    pub heading_sigma_deg: f64,
    pub heading_correlation_s: f64,
    /// White noise on top of it, degrees.
    pub heading_white_sigma_deg: f64,
    /// White noise on roll and pitch, degrees.
    pub tilt_sigma_deg: f64,
    pub imu_rate_hz: f64,
    pub gyro_sigma: f64,
    /// Constant yaw-rate bias, rad/s (0 = none); also drifts the heading unless the AHRS
    /// corrects it, which ArduSub's does through the compass, so only the rates carry it.
    pub gyro_bias: f64,
    pub accel_sigma: f64,
    pub pressure_rate_hz: f64,
    pub depth_sigma_m: f64,
    pub water_density: f64,
    pub atmospheric_pressure_pa: f64,
    pub water_temperature_c: f64,
}

impl Default for SensorModel {
    fn default() -> Self {
        Self {
            dvl_rate_hz: 5.0,
            dvl_velocity_sigma: 0.1,
            dvl_min_altitude_m: 0.05,
            dvl_max_altitude_m: 50.0,
            dvl_dropout_probability: 0.003,
            dvl_dropout_seconds: [1.0, 4.0],
            dvl_offset_m: [-0.1, 0.0, 0.2],
            attitude_rate_hz: 25.0,
            heading_sigma_deg: 1.0,
            heading_correlation_s: 120.0,
            heading_white_sigma_deg: 0.3,
            tilt_sigma_deg: 0.2,
            imu_rate_hz: 25.0,
            gyro_sigma: 0.003,
            gyro_bias: 0.0,
            accel_sigma: 0.02,
            pressure_rate_hz: 10.0,
            depth_sigma_m: 0.01,
            water_density: 1025.0,
            atmospheric_pressure_pa: 101_325.0,
            water_temperature_c: 15.0,
        }
    }
}

/// Produces each sensor's samples when they fall due.
pub struct Sensors {
    model: SensorModel,
    rng: ChaCha8Rng,
    /// Heading of the local frame's x axis (radians), to report yaw against true north.
    heading_offset: f64,
    next: [f64; 6],
    last_dvl: Option<f64>,
    dropout_until: f64,
    /// Current value of the correlated heading error, radians, and when it was last advanced.
    heading_error: Option<(f64, f64)>,
    /// Mission time to autopilot boot time.
    boot_offset: f64,
    unix_epoch_us: u64,
}

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

impl Sensors {
    pub fn new(model: SensorModel, rng: ChaCha8Rng, heading_offset: f64, boot_offset: f64, unix_epoch_us: u64) -> Self {
        Self {
            model,
            rng,
            heading_offset,
            next: [0.0; 6],
            last_dvl: None,
            dropout_until: -1.0,
            heading_error: None,
            boot_offset,
            unix_epoch_us,
        }
    }

    /// Samples due at the true state `s` (mission time `s.t`), given the seafloor depth below.
    pub fn sample(&mut self, s: &VehicleState, seafloor_depth: f64, out: &mut Vec<TelemetrySample>) {
        let m = self.model;
        let t = s.t;
        let boot = t + self.boot_offset;
        let periods =
            [1.0, 1.0, 1.0 / m.attitude_rate_hz, 1.0 / m.imu_rate_hz, 1.0 / m.pressure_rate_hz, 1.0 / m.dvl_rate_hz];
        for (i, period) in periods.iter().enumerate() {
            if t + 1e-9 < self.next[i] {
                continue;
            }
            self.next[i] += period;
            let sample = match i {
                0 => Some(TelemetrySample::Heartbeat { time_boot_s: boot }),
                1 => Some(TelemetrySample::SystemTime {
                    time_boot_s: boot,
                    unix_time_us: self.unix_epoch_us + (t * 1e6).round() as u64,
                }),
                2 => {
                    let tilt = m.tilt_sigma_deg.to_radians();
                    let bias = self.heading_error(t);
                    let white = m.heading_white_sigma_deg.to_radians() * gauss(&mut self.rng);
                    let yaw = s.pose.yaw + self.heading_offset + bias + white;
                    Some(TelemetrySample::Attitude(AttitudeSample {
                        time_boot_s: boot,
                        roll: tilt * gauss(&mut self.rng),
                        pitch: tilt * gauss(&mut self.rng),
                        yaw: crate::geometry::wrap_angle(yaw),
                        roll_rate: m.gyro_sigma * gauss(&mut self.rng),
                        pitch_rate: m.gyro_sigma * gauss(&mut self.rng),
                        yaw_rate: s.yaw_rate + m.gyro_bias + m.gyro_sigma * gauss(&mut self.rng),
                    }))
                }
                3 => Some(TelemetrySample::Imu(ImuSample {
                    time_boot_s: boot,
                    accel: [
                        s.accel.x + m.accel_sigma * gauss(&mut self.rng),
                        s.accel.y + m.accel_sigma * gauss(&mut self.rng),
                        // Specific force, as ArduPilot reports it: -g on z when level.
                        -9.80665 + m.accel_sigma * gauss(&mut self.rng),
                    ],
                    gyro: [
                        m.gyro_sigma * gauss(&mut self.rng),
                        m.gyro_sigma * gauss(&mut self.rng),
                        s.yaw_rate + m.gyro_bias + m.gyro_sigma * gauss(&mut self.rng),
                    ],
                })),
                4 => {
                    let depth = s.depth + m.depth_sigma_m * gauss(&mut self.rng);
                    Some(TelemetrySample::Pressure(PressureSample {
                        time_boot_s: boot,
                        pressure_pa: m.atmospheric_pressure_pa + m.water_density * 9.80665 * depth,
                        temperature_c: m.water_temperature_c,
                    }))
                }
                _ => self.dvl(s, seafloor_depth, boot),
            };
            out.extend(sample);
        }
    }

    /// Advances the Gauss-Markov heading error to `t` (exact discretisation) and returns it.
    fn heading_error(&mut self, t: f64) -> f64 {
        let sigma = self.model.heading_sigma_deg.to_radians();
        let tau = self.model.heading_correlation_s.max(1e-3);
        let next = match self.heading_error {
            None => sigma * gauss(&mut self.rng),
            Some((e, last)) => {
                let phi = (-(t - last).max(0.0) / tau).exp();
                phi * e + sigma * (1.0 - phi * phi).sqrt() * gauss(&mut self.rng)
            }
        };
        self.heading_error = Some((next, t));
        next
    }

    fn dvl(&mut self, s: &VehicleState, seafloor_depth: f64, boot: f64) -> Option<TelemetrySample> {
        let m = self.model;
        let t = s.t;
        let altitude = seafloor_depth - s.depth - m.dvl_offset_m[2];
        if self.rng.random::<f64>() < m.dvl_dropout_probability {
            let [lo, hi] = m.dvl_dropout_seconds;
            self.dropout_until = t + lo + (hi - lo) * self.rng.random::<f64>();
        }
        let lock = (m.dvl_min_altitude_m..=m.dvl_max_altitude_m).contains(&altitude) && t >= self.dropout_until;
        if !lock {
            // The extension drops invalid reports: nothing is sent, and the next report's
            // interval covers the gap.
            return None;
        }
        let dt = self.last_dvl.map_or(1.0 / m.dvl_rate_hz, |last| t - last);
        self.last_dvl = Some(t);
        // Velocity of the DVL head: vehicle velocity plus the lever arm's rotation.
        let lever = Point2::new(m.dvl_offset_m[0], m.dvl_offset_m[1]);
        let v = Point2::new(s.surge - s.yaw_rate * lever.y, s.sway + s.yaw_rate * lever.x);
        let sigma = m.dvl_velocity_sigma;
        let vx = v.x + sigma * gauss(&mut self.rng);
        let vy = v.y + sigma * gauss(&mut self.rng);
        // The vertical too: EKF3 fuses all three axes of VISION_POSITION_DELTA.
        let vz = s.heave + sigma * gauss(&mut self.rng);
        let fom = 0.002 + 0.004 * self.rng.random::<f64>();
        Some(TelemetrySample::Dvl(DvlSample {
            time_boot_s: boot,
            dt_s: dt,
            position_delta: [vx * dt, vy * dt, vz * dt],
            angle_delta: [0.0, 0.0, s.yaw_rate * dt],
            confidence: 100.0 * (1.0 - fom.min(0.4) / 0.4),
        }))
    }
}
