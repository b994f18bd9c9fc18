//! Relief displacement: a camera looking straight down from a few tens of metres sees the top of
//! a deck displaced away from the point under it by `h / (H - h)` of its distance, and the faces
//! turned towards that point between the waterline and the top. Its segmentation therefore marks
//! structure beyond the waterline on the far side of every object, up to a few metres at the
//! image's edge, while the sonar hears the waterline and the pilings. Removing that far strip
//! from the mask, given the camera's height and the tops' height, is what an orthophoto's "true
//! ortho" step does with a surface model; a segmented single frame has only these two numbers.

use super::MaskClass;
use super::mask::OverheadMap;
use crate::geometry::Point2;
use serde::{Deserialize, Serialize};

/// How the overhead image was taken, for removing relief displacement from its mask
/// (`[relief]` of a map file).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReliefDisplacement {
    /// The camera's height above the water, metres.
    pub camera_altitude_m: f64,
    /// The point straight under the camera, NED metres from the map's georeference.
    pub nadir_north_m: f64,
    pub nadir_east_m: f64,
    /// How far the structures' tops stand above the water (the decks' freeboard), metres.
    pub height_m: f64,
}

/// March step along a ray from the nadir, pixels.
const STEP_PX: f64 = 0.5;

impl ReliefDisplacement {
    /// Every impossible value, naming its key.
    pub fn problems(&self) -> Vec<String> {
        let mut p = Vec::new();
        for (k, v) in [("relief.nadir_north_m", self.nadir_north_m), ("relief.nadir_east_m", self.nadir_east_m)] {
            if !v.is_finite() {
                p.push(format!("{k}: {v} is not a number"));
            }
        }
        if !(self.camera_altitude_m.is_finite() && self.camera_altitude_m > 0.0) {
            p.push(format!("relief.camera_altitude_m: {} must be a positive number", self.camera_altitude_m));
        }
        if !(self.height_m.is_finite() && self.height_m >= 0.0 && self.height_m < 0.5 * self.camera_altitude_m) {
            p.push(format!(
                "relief.height_m: {} must be at least 0 and below half the camera's altitude",
                self.height_m
            ));
        }
        p
    }

    /// The mask with the displaced strip removed, from the structure and from the vessels: a
    /// pixel stays where the top seen from the camera over it is of its class too (it is then
    /// under the top), or where it lies in the nadir-facing half of its run of that class along
    /// the ray from the nadir (so that something lower than `height_m`, a piling, is thinned
    /// rather than lost).
    pub fn remove_from(&self, map: &OverheadMap) -> OverheadMap {
        let t = map.transform;
        let (nc, nr) = t.ned_to_pixel(Point2::new(self.nadir_north_m, self.nadir_east_m));
        let nadir = Point2::new(nc, nr);
        let k = self.camera_altitude_m / (self.camera_altitude_m - self.height_m);
        let mut corrected = map.clone();
        for class in [MaskClass::Structure, MaskClass::Vessel] {
            let at = |p: Point2| map.is_class(class, p.x.round() as i64, p.y.round() as i64);
            let displaced = map.pixels_of(class).filter(|&(c, r)| {
                let p = Point2::new(c as f64, r as f64);
                let v = p - nadir;
                let d = v.norm();
                if d < 1.0 || at(nadir + v.scale(k)) {
                    return false;
                }
                let u = v.scale(1.0 / d);
                // Distance to the run's far end, then whether the near end is at least as far.
                let mut out = STEP_PX;
                while at(p + u.scale(out)) {
                    out += STEP_PX;
                }
                let mut inward = STEP_PX;
                while inward < out && inward < d && at(p - u.scale(inward)) {
                    inward += STEP_PX;
                }
                inward >= out
            });
            let displaced: Vec<(usize, usize)> = displaced.collect();
            for (c, r) in displaced {
                corrected.clear(class, c, r);
            }
        }
        corrected
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::overhead::{Georeference, ImageGrid};

    fn georef() -> Georeference {
        Georeference { latitude_deg: 40.7, longitude_deg: -74.0, x_axis_heading_deg: 0.0 }
    }

    /// A mask of `w` x `h` pixels at 0.1 m, north-up, its top-left pixel centred at (0, 0) NED
    /// shifted by half a pixel; `structure(north, east)` paints it.
    fn mask(w: u32, h: u32, structure: impl Fn(f64, f64) -> bool) -> OverheadMap {
        painted(w, h, MaskClass::Structure, structure)
    }

    fn painted(w: u32, h: u32, class: MaskClass, on: impl Fn(f64, f64) -> bool) -> OverheadMap {
        let grid = ImageGrid { north_max: 0.0, east_min: 0.0, resolution: 0.1, width: w, height: h };
        let img = image::RgbImage::from_fn(w, h, |x, y| {
            let p = grid.pixel_center(x as f64, y as f64);
            image::Rgb(if on(p.x, p.y) { class.rgb() } else { MaskClass::Water.rgb() })
        });
        OverheadMap::from_mask_image(&img, &grid, georef())
    }

    #[test]
    fn the_far_strip_of_a_displaced_deck_goes_and_its_waterline_stays() {
        // Nadir at (-10, 10); a deck 4 m wide whose waterline footprint spans east 30..34 m,
        // north -12..-8, seen as far as 34 * k - 10 (k - 1) east from a camera at 60 m with
        // its top 1.5 m up: the sweep the simulator paints.
        let k = 60.0 / 58.5;
        let far = 10.0 + (34.0 - 10.0) * k;
        let m = mask(500, 200, |n, e| (-12.0..-8.0).contains(&n) && (30.0..far).contains(&e));
        let relief =
            ReliefDisplacement { camera_altitude_m: 60.0, nadir_north_m: -10.0, nadir_east_m: 10.0, height_m: 1.5 };
        assert!(relief.problems().is_empty());
        let c = relief.remove_from(&m);
        let east_extent = |m: &OverheadMap| {
            (0..500)
                .map(|col| col as f64 * 0.1 + 0.05)
                .filter(|&e| m.structure_at(Point2::new(-10.0, e)))
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), e| (lo.min(e), hi.max(e)))
        };
        let (lo, hi) = east_extent(&m);
        assert!((hi - far).abs() < 0.15 && (lo - 30.0).abs() < 0.15, "the painted sweep: {lo}..{hi}");
        let (lo, hi) = east_extent(&c);
        assert!((lo - 30.0).abs() < 0.15, "the nadir-facing waterline stays: {lo}");
        assert!((hi - 34.0).abs() < 0.25, "the far waterline is back at 34 m: {hi}");
    }

    #[test]
    fn a_moored_boat_loses_its_displaced_strip_too_and_stays_no_structure() {
        // The deck of the test above, painted as a vessel: the image saw its cabin displaced.
        let k = 60.0 / 58.5;
        let far = 10.0 + (34.0 - 10.0) * k;
        let m = painted(500, 200, MaskClass::Vessel, |n, e| (-12.0..-8.0).contains(&n) && (30.0..far).contains(&e));
        let relief =
            ReliefDisplacement { camera_altitude_m: 60.0, nadir_north_m: -10.0, nadir_east_m: 10.0, height_m: 1.5 };
        let c = relief.remove_from(&m);
        let on = |m: &OverheadMap, e: f64| m.vessel_at(Point2::new(-10.0, e));
        assert!(on(&m, 34.5) && !on(&c, 34.5), "the displaced strip goes");
        assert!(on(&c, 30.2) && on(&c, 33.7), "the waterline's hull stays");
        assert!(!c.structure_at(Point2::new(-10.0, 32.0)), "a vessel is no structure");
        assert_eq!(c.pixels_of(MaskClass::Structure).count(), 0);
    }

    #[test]
    fn something_lower_than_the_tops_is_thinned_not_lost() {
        // A 0.4 m piling 40 m from the nadir, painted with no sweep at all.
        let m = mask(600, 100, |n, e| (-5.2..-4.8).contains(&n) && (45.0..45.4).contains(&e));
        let relief =
            ReliefDisplacement { camera_altitude_m: 60.0, nadir_north_m: -5.0, nadir_east_m: 5.0, height_m: 1.5 };
        let c = relief.remove_from(&m);
        let before = m.pixels_of(MaskClass::Structure).count();
        let after = c.pixels_of(MaskClass::Structure).count();
        assert!(after > 0 && after < before && after * 3 >= before, "{before} -> {after} pixels");
    }

    #[test]
    fn impossible_values_are_named() {
        let r =
            ReliefDisplacement { camera_altitude_m: 0.0, nadir_north_m: f64::NAN, nadir_east_m: 0.0, height_m: -1.0 };
        let p = r.problems().join("; ");
        for key in ["camera_altitude_m", "nadir_north_m", "height_m"] {
            assert!(p.contains(key), "{p}");
        }
    }
}
