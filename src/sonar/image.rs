//! The polar sonar image the algorithms consume, independent of the wire layout.
#![warn(missing_docs)]

use super::protocol::SimplePing;

/// One ping as intensities over (range row, beam).
#[derive(Debug, Clone, PartialEq)]
pub struct PolarImage {
    /// Range rows.
    pub n_ranges: usize,
    /// Beams.
    pub n_beams: usize,
    /// Metres per range row; row `r` is centred at `(r + 0.5) * range_resolution`.
    pub range_resolution: f64,
    /// Beam bearings in radians, port (negative) to starboard (positive).
    pub bearings: Vec<f64>,
    /// 8-bit intensities, range-major: `intensity[r * n_beams + b]`.
    pub intensity: Vec<u8>,
}

/// The sonar's horizontal field of view in its own frame (x forward, y starboard): first and
/// last bearing (radians, port negative) and the range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fan {
    /// The port-most bearing, rad.
    pub min_bearing: f64,
    /// The starboard-most bearing, rad.
    pub max_bearing: f64,
    /// The range, metres.
    pub range_m: f64,
}

impl Fan {
    /// Whether a point of the sonar frame is inside the fan.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        let b = y.atan2(x);
        x.hypot(y) <= self.range_m && b >= self.min_bearing && b <= self.max_bearing
    }

    /// A fan that can be drawn as a Cartesian footprint: finite, non-empty, less than 180 deg.
    pub fn is_valid(&self) -> bool {
        let half_pi = std::f64::consts::FRAC_PI_2;
        self.range_m.is_finite()
            && self.range_m > 0.0
            && self.min_bearing > -half_pi
            && self.max_bearing < half_pi
            && self.min_bearing < self.max_bearing
    }
}

impl PolarImage {
    /// The field of view of this ping: its own bearing table and range.
    pub fn fan(&self) -> Fan {
        Fan {
            min_bearing: self.bearings.first().copied().unwrap_or(0.0),
            max_bearing: self.bearings.last().copied().unwrap_or(0.0),
            range_m: self.max_range(),
        }
    }

    /// The intensity of a cell; 0 (no echo) for a cell the image does not hold, so that no
    /// lookup ever leaves the image, whatever shape a ping from outside has.
    pub fn at(&self, row: usize, beam: usize) -> u8 {
        if row >= self.n_ranges || beam >= self.n_beams {
            return 0;
        }
        self.intensity.get(row * self.n_beams + beam).copied().unwrap_or(0)
    }

    /// Whether the intensities fill the declared rows and beams and every beam has a bearing.
    pub fn is_well_formed(&self) -> bool {
        self.n_ranges.checked_mul(self.n_beams) == Some(self.intensity.len())
            && self.bearings.len() == self.n_beams
            && self.range_resolution.is_finite()
            && self.range_resolution > 0.0
    }

    /// The range of row `row`'s centre, metres.
    pub fn range_of_row(&self, row: usize) -> f64 {
        (row as f64 + 0.5) * self.range_resolution
    }

    /// The far edge of the last row, metres.
    pub fn max_range(&self) -> f64 {
        self.n_ranges as f64 * self.range_resolution
    }

    /// Row and beam nearest to a (range, bearing) in the sonar frame, if inside the image.
    /// The row is tested as an index, not as a range: `range < max_range()` can still divide to
    /// `n_ranges` in floating point (a real 703-row ping did).
    pub fn cell_of(&self, range: f64, bearing: f64) -> Option<(usize, usize)> {
        let row = range / self.range_resolution;
        if !(row >= 0.0 && row < self.n_ranges as f64) {
            return None;
        }
        let (first, last) = (*self.bearings.first()?, *self.bearings.last()?);
        if !(bearing >= first && bearing <= last) {
            return None;
        }
        let beam = match self.bearings.binary_search_by(|b| b.total_cmp(&bearing)) {
            Ok(i) => i,
            Err(0) => 0,
            Err(i) if i >= self.bearings.len() => self.bearings.len() - 1,
            Err(i) => {
                if bearing - self.bearings[i - 1] < self.bearings[i] - bearing {
                    i - 1
                } else {
                    i
                }
            }
        };
        (beam < self.n_beams).then_some((row as usize, beam))
    }
}

impl From<&SimplePing> for PolarImage {
    /// Wider samples (16/32-bit) keep their most significant byte.
    fn from(p: &SimplePing) -> Self {
        let size = p.sample_size();
        let intensity =
            if size == 1 { p.image.clone() } else { p.image.chunks_exact(size).map(|s| s[size - 1]).collect() };
        Self {
            n_ranges: p.n_ranges as usize,
            n_beams: p.n_beams as usize,
            range_resolution: p.range_resolution,
            bearings: p.bearings.iter().map(|&b| (b as f64 / 100.0).to_radians()).collect(),
            intensity,
        }
    }
}
