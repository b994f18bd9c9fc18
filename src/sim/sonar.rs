//! Synthesis of Oculus M750d images from a world and a sonar pose.
//!
//! For every beam a horizontal ray is cast from the sonar; every underwater outline it crosses
//! is a vertical solid from the surface down to its draft (or the seafloor). Echoes are then
//! integrated over the vertical beam pattern:
//! - structure faces at their horizontal range, smeared over slant range by the elevation of the
//!   part of the face inside the vertical beam, with Lambertian echo strength `cos^2` of the 3-D
//!   incidence angle;
//! - the seafloor at every range beyond where the vertical beam (centred `tilt_deg` down)
//!   reaches it, Lambertian in the grazing angle;
//! - occlusion: a point is seen only if the straight path to it passes no solid between the
//!   surface and that solid's draft (so pilings under a deck are seen, and the seafloor behind
//!   a hull is seen only below the hull's keel);
//! - two-way spreading and absorption with the device's time-varying gain (TVG), the gain
//!   setting, Rayleigh speckle on signal plus background noise, a horizontal beam pattern (main
//!   lobe and side-lobe floor), a surface-bounce multipath ghost and a second-round-trip echo;
//! - 8-bit samples through the fire message's gamma.
//!
//! The model is pure: the same world, pose, configuration and random stream give the same image.

use super::world::{ObjectClass, World};
use crate::geometry::{Point2, Pose2, Shape};
use crate::sonar::protocol::FireConfig;
use crate::sonar::{PolarImage, SonarDevice, bearing_table, range_resolution};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Where the sonar sits on the vehicle (FRD body frame) and how far it looks down.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SonarMounting {
    /// Forward offset from the vehicle origin, metres.
    pub x_m: f64,
    /// Starboard offset, metres.
    pub y_m: f64,
    /// Downward offset, metres.
    pub z_m: f64,
    /// Yaw of the sonar's boresight relative to the vehicle's forward axis, degrees.
    pub yaw_deg: f64,
    /// Downward tilt of the boresight, degrees (BlueROV2 forward-looking mounts: 5-20).
    pub tilt_deg: f64,
}

impl Default for SonarMounting {
    fn default() -> Self {
        Self { x_m: 0.25, y_m: 0.0, z_m: 0.15, yaw_deg: 0.0, tilt_deg: 10.0 }
    }
}

impl SonarMounting {
    /// The sonar's planar pose in the world from the vehicle's.
    pub fn sonar_pose(&self, vehicle: &Pose2) -> Pose2 {
        vehicle.compose(&Pose2::new(self.x_m, self.y_m, self.yaw_deg.to_radians()))
    }
}

/// Acoustic and electronic parameters of the image model, all in one place.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SonarModel {
    /// Backscatter strength of concrete/timber structure at normal incidence, dB.
    pub structure_backscatter_db: f64,
    /// Backscatter strength of steel/GRP hulls at normal incidence, dB.
    pub hull_backscatter_db: f64,
    /// Lambertian backscatter constant of the seafloor (mud/sand), dB.
    pub seafloor_backscatter_db: f64,
    /// Absorption at the carrier, dB per metre one way (about 0.2 at 750 kHz in seawater).
    pub absorption_db_per_m: f64,
    /// Spreading the device's TVG compensates, as N in N log10(R) (two-way spreading is 40;
    /// extended targets grow by 10 log R, so 30 flattens the seafloor).
    pub tvg_log_factor: f64,
    /// Level, dB re full scale, of a normal-incidence structure echo at 10 m and 50 % gain.
    pub reference_level_db: f64,
    /// Background (electronic and ambient) noise power, dB re full scale.
    pub noise_floor_db: f64,
    /// dB of gain per percent of `gainPercent` away from 50 %.
    pub gain_db_per_percent: f64,
    /// Side-lobe floor of the horizontal beam pattern relative to the main lobe, dB.
    pub side_lobe_db: f64,
    /// Strength of the surface-bounce ghost relative to the direct echo, dB.
    pub surface_multipath_db: f64,
    /// Strength of the second round trip (echo at twice the range), dB.
    pub second_return_db: f64,
    /// How far beyond the nominal vertical aperture the beam pattern is integrated, as a multiple.
    pub vertical_pattern_extent: f64,
    /// Water temperature for the speed of sound, deg C.
    pub water_temperature_c: f64,
}

impl Default for SonarModel {
    fn default() -> Self {
        Self {
            structure_backscatter_db: -12.0,
            hull_backscatter_db: -8.0,
            seafloor_backscatter_db: -30.0,
            absorption_db_per_m: 0.2,
            tvg_log_factor: 30.0,
            reference_level_db: 8.0,
            noise_floor_db: -42.0,
            gain_db_per_percent: 0.4,
            side_lobe_db: -32.0,
            surface_multipath_db: -14.0,
            second_return_db: -22.0,
            vertical_pattern_extent: 1.6,
            water_temperature_c: 15.0,
        }
    }
}

/// Speed of sound (Medwin's formula) at temperature `t` deg C, salinity `s` ppt, depth `z` m.
pub fn speed_of_sound(t: f64, s: f64, z: f64) -> f64 {
    1449.2 + 4.6 * t - 0.055 * t * t + 0.00029 * t * t * t + (1.34 - 0.01 * t) * (s - 35.0) + 0.016 * z
}

/// One solid crossed by a beam's ray.
#[derive(Debug, Clone, Copy)]
struct Crossing {
    t_in: f64,
    t_out: f64,
    /// Depth its underwater part reaches, metres.
    draft: f64,
    /// cos of the horizontal angle between the ray and the face normal.
    cos_incidence: f64,
    backscatter_db: f64,
}

/// What an image is synthesised from: where the sonar is and what it was asked for.
#[derive(Debug, Clone, Copy)]
pub struct PingGeometry {
    /// The sonar head's planar pose in the world's local frame.
    pub pose: Pose2,
    /// Depth of the sonar head, metres.
    pub depth_m: f64,
    pub tilt_deg: f64,
}

/// Which parts of a world reflect sound, prepared once per world (or per mission state).
pub struct AcousticScene {
    solids: Vec<Solid>,
    seafloor: super::world::Seafloor,
}

struct Solid {
    shape: Shape,
    centre: Point2,
    radius: f64,
    draft: Option<f64>,
    backscatter_db: f64,
}

impl AcousticScene {
    /// The underwater outlines of everything present during the mission.
    pub fn of_mission(world: &World, model: &SonarModel) -> Self {
        let mut solids = Vec::new();
        for o in world.mission_objects() {
            let base = match o.class {
                ObjectClass::Structure => model.structure_backscatter_db,
                ObjectClass::Vessel => model.hull_backscatter_db,
            };
            let bs = base + 10.0 * o.reflectivity.max(1e-3).log10();
            for s in &o.underwater {
                let (lo, hi) = s.bounds();
                let centre = (lo + hi).scale(0.5);
                solids.push(Solid {
                    shape: s.clone(),
                    centre,
                    radius: hi.distance(lo) / 2.0,
                    draft: o.draft_m,
                    backscatter_db: bs,
                });
            }
        }
        Self { solids, seafloor: world.seafloor }
    }
}

/// The image model for one fire configuration, with its tables precomputed: bearings, range
/// rows, the horizontal beam pattern and the speckle quantiles. One verb: [`Self::synthesize`].
pub struct SonarSynthesizer {
    model: SonarModel,
    fire: FireConfig,
    device: SonarDevice,
    range: f64,
    res: f64,
    n_rows: usize,
    bearings: Vec<f64>,
    /// Per beam: first neighbour and normalised main-lobe weights.
    lobes: Vec<(usize, Vec<f32>)>,
    /// Echo level relative to 10 m after two-way loss and TVG, per row.
    row_gain: Vec<f64>,
    /// ln of an Exp(1) variate at 65,536 quantiles: intensity speckle.
    ln_exponential: Vec<f32>,
    /// 8-bit output for ln(power) in [LN_P_MIN, 0].
    output_lut: Vec<u8>,
}

const LN_P_MIN: f32 = -23.0;
const LUT_STEPS: f32 = 4096.0;

impl SonarSynthesizer {
    /// `sound_speed` is the speed of sound the sonar uses (from the fire message, or its own
    /// estimate from salinity and temperature when the fire says 0).
    pub fn new(model: SonarModel, fire: FireConfig, sound_speed: f64) -> Self {
        let device = SonarDevice::m750d(fire.master_mode);
        let range = device.effective_range(&fire);
        let c = if fire.speed_of_sound > 0.0 { fire.speed_of_sound } else { sound_speed };
        let (res, rows) = range_resolution(range, c, fire.master_mode);
        let n_rows = rows as usize;
        let table = bearing_table(fire.beams() as usize, device.half_aperture_deg);
        let bearings: Vec<f64> = table.iter().map(|&b| (b as f64 / 100.0).to_radians()).collect();
        let bw = device.beam_width_deg.to_radians();
        let lobes = (0..bearings.len())
            .map(|b| {
                let mut k = b;
                while k > 0 && bearings[b] - bearings[k - 1] < 1.5 * bw {
                    k -= 1;
                }
                let first = k;
                let mut w = Vec::new();
                while k < bearings.len() && bearings[k] - bearings[b] < 1.5 * bw {
                    let u = (bearings[k] - bearings[b]) / bw;
                    w.push((-4.0 * std::f64::consts::LN_2 * u * u).exp());
                    k += 1;
                }
                let sum: f64 = w.iter().sum();
                (first, w.iter().map(|x| (x / sum) as f32).collect())
            })
            .collect();
        let row_gain = (0..n_rows)
            .map(|row| {
                let r = ((row as f64 + 0.5) * res).max(0.5);
                let alpha = 2.0 * model.absorption_db_per_m * (r - 10.0);
                let two_way = 40.0 * (r / 10.0).log10() + alpha;
                let tvg = model.tvg_log_factor * (r / 10.0).log10() + alpha;
                db(tvg - two_way)
            })
            .collect();
        let ln_exponential = (0..65536).map(|i| (-((i as f64 + 0.5) / 65536.0).ln()).ln() as f32).collect();
        let gamma = match fire.gamma {
            0 | 255 => 1.0,
            g => g as f64 / 255.0,
        };
        let output_lut = (0..=LUT_STEPS as usize)
            .map(|i| {
                let ln_p = LN_P_MIN as f64 * (1.0 - i as f64 / LUT_STEPS as f64);
                // amplitude^gamma = power^(gamma / 2)
                (255.0 * (ln_p * gamma / 2.0).exp()).round() as u8
            })
            .collect();
        Self { model, fire, device, range, res, n_rows, bearings, lobes, row_gain, ln_exponential, output_lut }
    }

    /// The field of view every ping of this synthesiser has.
    pub fn fan(&self) -> crate::sonar::Fan {
        crate::sonar::Fan {
            min_bearing: self.bearings.first().copied().unwrap_or(0.0),
            max_bearing: self.bearings.last().copied().unwrap_or(0.0),
            range_m: self.n_rows as f64 * self.res,
        }
    }

    /// Synthesises one ping at `geometry`; `rng` supplies the speckle and noise.
    pub fn synthesize<R: Rng>(&self, scene: &AcousticScene, geometry: &PingGeometry, rng: &mut R) -> PolarImage {
        let model = &self.model;
        let (res, n_rows, range) = (self.res, self.n_rows, self.range);
        let bearings = &self.bearings;
        let n_beams = bearings.len();
        let origin = geometry.pose.translation();
        let zs = geometry.depth_m;

        // Rays crossing each solid, found from the solid's angular extent seen from the sonar.
        let mut crossings: Vec<Vec<Crossing>> = vec![Vec::new(); n_beams];
        for s in &scene.solids {
            let d = s.centre.distance(origin);
            if d - s.radius > range {
                continue;
            }
            let (b_lo, b_hi) = if d <= s.radius {
                (bearings[0], bearings[n_beams - 1])
            } else {
                let centre = s.centre - origin;
                let az = crate::geometry::wrap_angle(centre.y.atan2(centre.x) - geometry.pose.yaw);
                let half = (s.radius / d).asin() + 1e-3;
                (az - half, az + half)
            };
            let first = bearings.partition_point(|&b| b < b_lo);
            let last = bearings.partition_point(|&b| b <= b_hi);
            for (beam, &bearing) in bearings.iter().enumerate().take(last).skip(first) {
                let dir = Point2::new(1.0, 0.0).rotate(geometry.pose.yaw + bearing);
                if let Some(x) = s.shape.intersect_ray(origin, dir) {
                    let hit = origin + dir.scale(x.t_in);
                    let floor = scene.seafloor.depth_at(hit);
                    crossings[beam].push(Crossing {
                        t_in: x.t_in,
                        t_out: x.t_out,
                        draft: s.draft.map_or(floor, |d| d.min(floor)),
                        cos_incidence: -x.normal.dot(dir),
                        backscatter_db: s.backscatter_db,
                    });
                }
            }
        }

        let gain_db = model.gain_db_per_percent * (self.fire.gain_percent - 50.0);
        let tilt = -geometry.tilt_deg.to_radians();
        let va = self.device.vertical_aperture_deg.to_radians();
        let pattern = |phi: f64| {
            // One-way Gaussian power pattern, -3 dB at +-va/2; two-way is its square.
            let u = (phi - tilt) / va;
            (-2.0 * 4.0 * std::f64::consts::LN_2 * u * u).exp()
        };
        let row_of = |r: f64| (r / res) as usize;
        let base = db(model.reference_level_db + gain_db);
        let n_phi = 32;
        let phi_half = 0.5 * va * model.vertical_pattern_extent;
        let dphi = 2.0 * phi_half / n_phi as f64;

        // The seafloor below the sonar, per row (exact for a flat floor; beams over sloping
        // bathymetry are recomputed below).
        let depth0 = scene.seafloor.depth_at(origin);
        let flat = matches!(scene.seafloor, super::world::Seafloor::Flat { .. });
        let floor_echo = |row: usize, h: f64| -> Option<(f64, f64)> {
            let r = (row as f64 + 0.5) * res;
            if h <= 0.0 || r <= h {
                return None;
            }
            let rho = (r * r - h * h).sqrt();
            let grazing = h.atan2(rho);
            let p = pattern(-grazing);
            if p < 1e-6 {
                return None;
            }
            let sin_g = grazing.sin();
            // Ensonified area grows with range and with 1/cos(grazing) across the range cell.
            let area = (r / 10.0) * (res / 0.1) / grazing.cos().max(0.05);
            let e = base
                * db(model.seafloor_backscatter_db - model.structure_backscatter_db)
                * sin_g
                * sin_g
                * area
                * p
                * self.row_gain[row];
            Some((rho, e))
        };
        let floor_rows: Vec<Option<(f64, f64)>> = (0..n_rows).map(|row| floor_echo(row, depth0 - zs)).collect();

        let mut energy = vec![0.0f64; n_rows * n_beams];
        for beam in 0..n_beams {
            let xs = &mut crossings[beam];
            xs.sort_by(|a, b| a.t_in.total_cmp(&b.t_in));
            let xs = &*xs;
            let column = |row: usize| row * n_beams + beam;
            // Whether the straight path to horizontal distance rho, depth z is clear.
            let visible = |rho: f64, z: f64, own: Option<usize>| {
                xs.iter().enumerate().take_while(|(_, x)| x.t_in < rho).all(|(i, x)| {
                    if Some(i) == own {
                        return true;
                    }
                    let at = |t: f64| zs + (z - zs) * t / rho;
                    let blocked = |zl: f64| zl >= 0.0 && zl <= x.draft;
                    !(blocked(at(x.t_in)) || blocked(at(x.t_out.min(rho))))
                })
            };
            // Structure faces, integrated over the vertical beam pattern.
            for (i, x) in xs.iter().enumerate() {
                let rho = x.t_in;
                for k in 0..n_phi {
                    let phi = tilt - phi_half + (k as f64 + 0.5) * dphi;
                    let z = zs - rho * phi.tan();
                    if z < 0.0 || z > x.draft || !visible(rho, z, Some(i)) {
                        continue;
                    }
                    let r = rho / phi.cos();
                    let row = row_of(r);
                    if row >= n_rows {
                        continue;
                    }
                    let cos_inc = (x.cos_incidence * phi.cos()).max(0.0);
                    // A vertical strip of the face, as a share of the vertical aperture.
                    let e = base
                        * db(x.backscatter_db - model.structure_backscatter_db)
                        * cos_inc
                        * cos_inc
                        * pattern(phi)
                        * self.row_gain[row]
                        * (dphi / va);
                    energy[column(row)] += e;
                    // The echo that also bounced off the sea surface, and the second round trip.
                    let ghost = row_of(0.5 * (r + rho.hypot(z + zs)));
                    if ghost < n_rows {
                        energy[column(ghost)] += e * db(model.surface_multipath_db);
                    }
                    let second = row_of(2.0 * r);
                    if second < n_rows {
                        energy[column(second)] += e * db(model.second_return_db);
                    }
                }
            }
            // The seafloor, where the path to it is clear.
            let dir = Point2::new(1.0, 0.0).rotate(geometry.pose.yaw + bearings[beam]);
            for row in 0..n_rows {
                let (echo, floor_depth) = if flat {
                    (floor_rows[row], depth0)
                } else {
                    // One refinement of where this range meets a sloping floor.
                    let guess = floor_rows[row].map_or(0.0, |(rho, _)| rho);
                    let d = scene.seafloor.depth_at(origin + dir.scale(guess));
                    (floor_echo(row, d - zs), d)
                };
                let Some((rho, e)) = echo else { continue };
                if xs.is_empty() || visible(rho, floor_depth, None) {
                    energy[column(row)] += e;
                }
            }
        }

        // Horizontal beam pattern: Gaussian main lobe of the device's beam width, plus a
        // side-lobe floor over the whole fan (strong echoes paint an arc across all beams).
        let sl = db(model.side_lobe_db) * 8.0 / n_beams as f64;
        let noise = db(model.noise_floor_db);
        let mut intensity = vec![0u8; n_rows * n_beams];
        let mut bits = 0u32;
        for row in 0..n_rows {
            let line = &energy[row * n_beams..(row + 1) * n_beams];
            let floor = sl * line.iter().sum::<f64>() + noise;
            for (b, out) in intensity[row * n_beams..(row + 1) * n_beams].iter_mut().enumerate() {
                let (first, w) = &self.lobes[b];
                let lobe: f32 = w.iter().zip(&line[*first..]).map(|(w, e)| w * *e as f32).sum();
                // Signal plus noise is circular Gaussian: intensity is exponential with the
                // total power (Rayleigh amplitude), then the sonar's gamma and 8-bit scaling.
                if b % 2 == 0 {
                    bits = rng.next_u32();
                }
                let q = if b % 2 == 0 { bits & 0xFFFF } else { bits >> 16 };
                let ln_p = (lobe + floor as f32).ln() + self.ln_exponential[q as usize];
                let i = ((ln_p - LN_P_MIN) / -LN_P_MIN * LUT_STEPS).clamp(0.0, LUT_STEPS) as usize;
                *out = self.output_lut[i];
            }
        }
        PolarImage { n_ranges: n_rows, n_beams, range_resolution: res, bearings: bearings.clone(), intensity }
    }
}

fn db(x: f64) -> f64 {
    10f64.powf(x / 10.0)
}
