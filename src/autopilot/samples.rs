//! Sensor samples as ArduSub reports them, each with its time of validity on the autopilot's
//! boot clock (seconds).

/// ATTITUDE: AHRS Euler angles (rad, NED) and body rates (rad/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeSample {
    pub time_boot_s: f64,
    pub roll: f64,
    pub pitch: f64,
    pub yaw: f64,
    pub roll_rate: f64,
    pub pitch_rate: f64,
    pub yaw_rate: f64,
}

/// SCALED_IMU2: accelerations (m/s^2, body FRD) and rates (rad/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuSample {
    pub time_boot_s: f64,
    pub accel: [f64; 3],
    pub gyro: [f64; 3],
}

/// RAW_IMU: the first IMU's specific force (m/s^2), rates (rad/s) and calibrated magnetic field
/// (gauss), body FRD. (Some vehicles send SCALED_IMU2 as zeros; RAW_IMU is the first IMU's.)
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawImuSample {
    pub time_boot_s: f64,
    pub accel: [f64; 3],
    pub gyro: [f64; 3],
    pub field: [f64; 3],
}

/// SCALED_PRESSURE2 from the Bar30: absolute pressure (Pa) and water temperature (deg C).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PressureSample {
    pub time_boot_s: f64,
    pub pressure_pa: f64,
    pub temperature_c: f64,
}

/// One DVL velocity report relayed as VISION_POSITION_DELTA: body-frame displacement over
/// `dt_s` seconds ending at `time_boot_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DvlSample {
    pub time_boot_s: f64,
    pub dt_s: f64,
    /// Forward, starboard, down, metres.
    pub position_delta: [f64; 3],
    pub angle_delta: [f64; 3],
    /// 0..=100 from the DVL's figure of merit.
    pub confidence: f64,
}

/// Anything the autopilot link carries that the simulator produces.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TelemetrySample {
    Heartbeat { time_boot_s: f64 },
    SystemTime { time_boot_s: f64, unix_time_us: u64 },
    Attitude(AttitudeSample),
    Imu(ImuSample),
    RawImu(RawImuSample),
    Pressure(PressureSample),
    Dvl(DvlSample),
}
