//! Smallest-of cell-averaging CFAR (SOCA) along range, beam by beam, plus an intensity gate.
//!
//! For the cell under test at row `r`, the leading window is rows `r-G-T .. r-G-1` and the
//! lagging window rows `r+G+1 .. r+G+T` (`T` training and `G` guard cells per side, half of the
//! configured totals). A detection needs `x > tau * min(mean_lead, mean_lag)` and `x > gate`.
//! Rows within `T + G` of either end are never detections.
//!
//! The threshold factor comes from the false-alarm probability for exponentially distributed
//! cells (square-law detection in white Gaussian noise): with `n = T`,
//! `Pfa / 2 = (2 + tau/n)^-n sum_{k<n} C(n-1+k, k) (2 + tau/n)^-k`, solved by bisection.
//! Running sums make the whole image O(pixels).

use crate::sonar::PolarImage;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CfarConfig {
    /// Training cells, both sides together (even).
    pub training_cells: usize,
    /// Guard cells, both sides together (even).
    pub guard_cells: usize,
    pub false_alarm_probability: f64,
    /// Minimum raw intensity of a detection.
    pub intensity_gate: u8,
}

impl Default for CfarConfig {
    fn default() -> Self {
        Self { training_cells: 40, guard_cells: 10, false_alarm_probability: 0.1, intensity_gate: 85 }
    }
}

/// ln C(n-1+k, k)
fn ln_binomial(n: usize, k: usize) -> f64 {
    ln_gamma((n + k) as f64) - ln_gamma((k + 1) as f64) - ln_gamma(n as f64)
}

/// Lanczos approximation of ln Gamma(x), x > 0 (relative error below 1e-13).
fn ln_gamma(x: f64) -> f64 {
    const G: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        return (std::f64::consts::PI / (std::f64::consts::PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let t = x + 7.5;
    let a = G.iter().enumerate().skip(1).fold(G[0], |a, (i, g)| a + g / (x + i as f64));
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// The SOCA false-alarm probability of threshold factor `tau` with `n` cells per side.
pub fn soca_false_alarm(tau: f64, n: usize) -> f64 {
    let b = 2.0 + tau / n as f64;
    let sum: f64 = (0..n).map(|k| (ln_binomial(n, k) - (n + k) as f64 * b.ln()).exp()).sum();
    2.0 * sum
}

/// The threshold factor for a false-alarm probability (bisection; the function is monotone).
pub fn soca_threshold(pfa: f64, n: usize) -> f64 {
    let (mut lo, mut hi) = (0.0f64, 1000.0f64);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if soca_false_alarm(mid, n) > pfa { lo = mid } else { hi = mid }
    }
    0.5 * (lo + hi)
}

/// The detector, built once from its configuration.
#[derive(Debug, Clone)]
pub struct Cfar {
    config: CfarConfig,
    tau: f64,
}

impl Cfar {
    pub fn new(config: CfarConfig) -> Self {
        let n = (config.training_cells / 2).max(1);
        Self { config, tau: soca_threshold(config.false_alarm_probability.clamp(1e-12, 0.999), n) }
    }

    /// Detections as (row, beam), in row-major order.
    pub fn detect(&self, img: &PolarImage) -> Vec<(usize, usize)> {
        let (rows, beams) = (img.n_ranges, img.n_beams);
        let t = (self.config.training_cells / 2).max(1);
        let g = self.config.guard_cells / 2;
        let mut out = Vec::new();
        if rows < 2 * (t + g) + 1 || !img.is_well_formed() {
            return out;
        }
        let scale = self.tau / t as f64;
        let gate = self.config.intensity_gate as u32;
        // prefix[r * beams + b] = sum of rows < r in beam b.
        let mut prefix = vec![0u32; (rows + 1) * beams];
        for r in 0..rows {
            let (done, next) = prefix.split_at_mut((r + 1) * beams);
            let prev = &done[r * beams..];
            let line = &img.intensity[r * beams..(r + 1) * beams];
            for b in 0..beams {
                next[b] = prev[b] + line[b] as u32;
            }
        }
        let sum = |a: usize, z: usize, b: usize| prefix[z * beams + b] - prefix[a * beams + b];
        for r in (t + g)..(rows - t - g) {
            for b in 0..beams {
                let x = img.intensity[r * beams + b] as u32;
                if x <= gate {
                    continue;
                }
                let lead = sum(r - g - t, r - g, b);
                let lag = sum(r + g + 1, r + g + 1 + t, b);
                if x as f64 > scale * lead.min(lag) as f64 {
                    out.push((r, b));
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn threshold_matches_the_reference_values() {
        // Reference values from the authors' formula (shared/reference/bruce_slam_facts.md 1.5).
        for (n, pfa, tau) in [(20, 0.1, 2.7491), (20, 0.01, 5.7550), (20, 0.05, 3.6252), (10, 0.1, 3.0604)] {
            let got = soca_threshold(pfa, n);
            assert!((got - tau).abs() < 5e-4, "n {n} pfa {pfa}: {got} vs {tau}");
        }
    }

    #[test]
    fn false_alarm_rate_on_pure_noise_matches_the_configuration() {
        for pfa in [0.1, 0.01] {
            let cfar =
                Cfar::new(CfarConfig { false_alarm_probability: pfa, intensity_gate: 0, ..CfarConfig::default() });
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
            let (rows, beams) = (600, 256);
            // Exponential (square-law) noise, mean 40, quantised to 8 bits.
            let intensity: Vec<u8> = (0..rows * beams)
                .map(|_| (-40.0 * rng.random::<f64>().max(1e-12).ln()).round().min(255.0) as u8)
                .collect();
            let img = PolarImage {
                n_ranges: rows,
                n_beams: beams,
                range_resolution: 0.05,
                bearings: vec![0.0; beams],
                intensity,
            };
            let tested = (rows - 50) * beams;
            let rate = cfar.detect(&img).len() as f64 / tested as f64;
            assert!((rate / pfa - 1.0).abs() < 0.15, "pfa {pfa}: measured {rate}");
        }
    }
}
