//! Sensor samples as ArduSub reports them, each with its time of validity on the autopilot's
//! boot clock (seconds).
#![warn(missing_docs)]

/// ATTITUDE: AHRS Euler angles (rad, NED) and body rates (rad/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeSample {
    /// Time of validity on the autopilot's boot clock, seconds.
    pub time_boot_s: f64,
    /// Roll, rad.
    pub roll: f64,
    /// Pitch, rad.
    pub pitch: f64,
    /// Yaw, rad clockwise from north.
    pub yaw: f64,
    /// Roll rate, rad/s.
    pub roll_rate: f64,
    /// Pitch rate, rad/s.
    pub pitch_rate: f64,
    /// Yaw rate, rad/s.
    pub yaw_rate: f64,
}

/// SCALED_IMU2: accelerations (m/s^2, body FRD) and rates (rad/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuSample {
    /// Time of validity on the autopilot's boot clock, seconds.
    pub time_boot_s: f64,
    /// Specific force, m/s^2, body FRD.
    pub accel: [f64; 3],
    /// Angular rate, rad/s, body FRD.
    pub gyro: [f64; 3],
}

/// RAW_IMU: the first IMU's specific force (m/s^2), rates (rad/s) and calibrated magnetic field
/// (gauss), body FRD. (Some vehicles send SCALED_IMU2 as zeros; RAW_IMU is the first IMU's.)
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawImuSample {
    /// Time of validity on the autopilot's boot clock, seconds.
    pub time_boot_s: f64,
    /// Specific force, m/s^2, body FRD.
    pub accel: [f64; 3],
    /// Angular rate, rad/s, body FRD.
    pub gyro: [f64; 3],
    /// Calibrated magnetic field, gauss, body FRD.
    pub field: [f64; 3],
}

/// SCALED_PRESSURE2 from the Bar30: absolute pressure (Pa) and water temperature (deg C).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PressureSample {
    /// Time of validity on the autopilot's boot clock, seconds.
    pub time_boot_s: f64,
    /// Absolute pressure, Pa.
    pub pressure_pa: f64,
    /// Water temperature, deg C.
    pub temperature_c: f64,
}

/// One DVL velocity report relayed as VISION_POSITION_DELTA: body-frame displacement over
/// `dt_s` seconds ending at `time_boot_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DvlSample {
    /// End of the report's interval on the autopilot's boot clock, seconds.
    pub time_boot_s: f64,
    /// Length of the report's interval, seconds.
    pub dt_s: f64,
    /// Forward, starboard, down, metres.
    pub position_delta: [f64; 3],
    /// Rotation over the interval (roll, pitch, yaw), rad.
    pub angle_delta: [f64; 3],
    /// 0..=100 from the DVL's figure of merit.
    pub confidence: f64,
}

/// Anything the autopilot link carries that the simulator produces.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TelemetrySample {
    /// HEARTBEAT: the autopilot is alive.
    Heartbeat {
        /// When it came, on the autopilot's boot clock, seconds.
        time_boot_s: f64,
    },
    /// SYSTEM_TIME: the autopilot's boot clock against UNIX time (microseconds).
    SystemTime {
        /// The autopilot's boot clock, seconds.
        time_boot_s: f64,
        /// UNIX time at that instant, microseconds (0 while the autopilot has none).
        unix_time_us: u64,
    },
    /// ATTITUDE.
    Attitude(AttitudeSample),
    /// SCALED_IMU2.
    Imu(ImuSample),
    /// RAW_IMU.
    RawImu(RawImuSample),
    /// SCALED_PRESSURE2.
    Pressure(PressureSample),
    /// VISION_POSITION_DELTA from the DVL.
    Dvl(DvlSample),
}
