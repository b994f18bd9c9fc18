//! What the M750d does with a fire request: its bearing table, its range resolution, its
//! apertures. Facts and inferences from `shared/reference/oculus_protocol.md` sections 5-6.
#![warn(missing_docs)]

use super::protocol::FireConfig;

/// Measured carrier of a real M750d in low-frequency mode.
pub const M750D_LF_FREQUENCY_HZ: f64 = 748_005.3;
pub const M750D_HF_FREQUENCY_HZ: f64 = 1_200_000.0;
/// Device id the simulator and the emulator give their sonar.
pub const M750D_DEVICE_ID: u16 = 33518;

/// Beam bearings in hundredths of a degree, uniform in sin(theta) over +-`half_aperture_deg`:
/// `trunc(100 deg(asin(-sin A + 2 sin A i / (N - 1))))`. This reproduces a real M750d 256-beam
/// table exactly (reference section 5.3).
pub fn bearing_table(n_beams: usize, half_aperture_deg: f64) -> Vec<i16> {
    let s = half_aperture_deg.to_radians().sin();
    (0..n_beams)
        .map(|i| {
            let u = if n_beams > 1 { -s + 2.0 * s * i as f64 / (n_beams - 1) as f64 } else { 0.0 };
            let cdeg = 100.0 * u.clamp(-1.0, 1.0).asin().to_degrees();
            // Nudge away from zero so that exact values (e.g. 6500) survive rounding error.
            (cdeg + 1e-7 * cdeg.signum()).trunc() as i16
        })
        .collect()
}

/// Range resolution `c k / 75 MHz` for an integer `k`, and the number of rows
/// `floor(range / resolution)`. The one measured M750d point (12 m, LF: k = 1600, 372 rows) and
/// the M1200d points suggest the sonar keeps the row count near constant as the range changes;
/// we scale `k` with the range from that point. [inferred, documented in the reference]
pub fn range_resolution(range_m: f64, speed_of_sound: f64, master_mode: u8) -> (f64, u16) {
    let k_per_metre = if master_mode == 2 { 143.0 / 2.0 } else { 1600.0 / 12.0 };
    let k = (range_m * k_per_metre).round().max(1.0);
    let res = speed_of_sound * k / 75.0e6;
    let rows = (range_m / res).floor().clamp(1.0, u16::MAX as f64) as u16;
    (res, rows)
}

/// The imaging geometry of one frequency mode of the sonar.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SonarDevice {
    /// Carrier frequency, Hz.
    pub frequency_hz: f64,
    /// Half the horizontal aperture, degrees (the outer beams' bearing).
    pub half_aperture_deg: f64,
    /// The vertical (elevation) aperture, degrees.
    pub vertical_aperture_deg: f64,
    /// -3 dB azimuth beam width.
    pub beam_width_deg: f64,
    /// The longest range the mode images, metres.
    pub max_range_m: f64,
}

impl SonarDevice {
    /// The M750d in the mode a fire message selects (1 = 750 kHz, 2 = 1.2 MHz).
    pub fn m750d(master_mode: u8) -> Self {
        if master_mode == 2 {
            // HF aperture 70 deg is the usual datasheet figure (unverified, reference 6).
            Self {
                frequency_hz: M750D_HF_FREQUENCY_HZ,
                half_aperture_deg: 35.0,
                vertical_aperture_deg: 12.0,
                beam_width_deg: 0.6,
                max_range_m: 40.0,
            }
        } else {
            Self {
                frequency_hz: M750D_LF_FREQUENCY_HZ,
                half_aperture_deg: 65.0,
                vertical_aperture_deg: 20.0,
                beam_width_deg: 1.0,
                max_range_m: 120.0,
            }
        }
    }

    /// The range the sonar actually uses for a request (percent ranges are of the maximum).
    pub fn effective_range(&self, fire: &FireConfig) -> f64 {
        let r = if fire.flags & super::protocol::flags::RANGE_IN_METRES != 0 {
            fire.range
        } else {
            fire.range / 100.0 * self.max_range_m
        };
        if r.is_finite() { r.clamp(0.1, self.max_range_m) } else { self.max_range_m }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_is_symmetric_and_uniform_in_sine() {
        let t = bearing_table(256, 65.0);
        assert_eq!(t[0], -6500);
        assert_eq!(t[255], 6500);
        for i in 0..256 {
            assert_eq!(t[i], -t[255 - i]);
        }
        // Steps about 0.40 deg at the centre and about 0.95 deg at the edges.
        let centre = (t[128] - t[127]) as f64 / 100.0;
        let edge = (t[1] - t[0]) as f64 / 100.0;
        assert!((0.35..0.45).contains(&centre), "{centre}");
        assert!((0.85..1.05).contains(&edge), "{edge}");
    }

    #[test]
    fn twelve_metres_gives_the_measured_rows() {
        let (res, rows) = range_resolution(12.0, 1511.64, 1);
        assert!((res - 1511.64 * 1600.0 / 75e6).abs() < 1e-12);
        assert_eq!(rows, 372);
    }
}
