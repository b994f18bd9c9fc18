//! A structure mask from vector outlines: GeoJSON polygons, lines and points of piers, quays,
//! breakwaters and pilings in WGS84 (what OpenStreetMap exports for `man_made=pier`,
//! `man_made=breakwater` and quay walls), rasterised row by row onto a north-up grid. This is
//! how a harbour without a segmented image gets a map.

use super::georef::Georeference;
use super::grid::MaskClass;
use super::mask::{MaskBuilder, OverheadMap, PixelTransform};
use crate::geometry::Point2;
use geojson::{GeoJson, Geometry, GeometryValue, Position};
use std::f64::consts::TAU;

/// How the outlines become a grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rasterisation {
    /// Metres per pixel.
    pub resolution_m: f64,
    /// Lines (a quay wall drawn as a line) and points (a piling) are this wide, metres.
    pub line_width_m: f64,
    /// Water kept around the outlines' extent, metres: the sonar looks past the last pier.
    pub margin_m: f64,
}

/// A filled area: its rings (outer boundary and holes) in NED metres, filled even-odd.
struct Area {
    rings: Vec<Vec<Point2>>,
    north: (f64, f64),
}

impl Area {
    fn new(rings: Vec<Vec<Point2>>) -> Option<Self> {
        let rings: Vec<Vec<Point2>> = rings.into_iter().filter(|r| r.len() >= 3).collect();
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for p in rings.iter().flatten() {
            lo = lo.min(p.x);
            hi = hi.max(p.x);
        }
        (!rings.is_empty() && lo.is_finite() && hi.is_finite()).then_some(Self { rings, north: (lo, hi) })
    }

    /// Eastings where the ring edges cross the parallel `north`, sorted.
    fn crossings(&self, north: f64, out: &mut Vec<f64>) {
        out.clear();
        for ring in &self.rings {
            for (i, a) in ring.iter().enumerate() {
                let b = ring[(i + 1) % ring.len()];
                if (a.x <= north) != (b.x <= north) {
                    out.push(a.y + (north - a.x) / (b.x - a.x) * (b.y - a.y));
                }
            }
        }
        out.sort_by(f64::total_cmp);
    }
}

/// What went wrong with the outlines (the caller names the file).
#[derive(Debug, Clone, PartialEq)]
pub enum OutlineProblem {
    NotGeoJson(String),
    NoStructure,
    TooLarge { width: usize, height: usize },
    BadResolution,
}

impl std::fmt::Display for OutlineProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::NotGeoJson(m) => write!(f, "not GeoJSON: {m}"),
            Self::NoStructure => write!(f, "holds no polygon, line or point with coordinates: the mask would be empty"),
            Self::TooLarge { width, height } => {
                write!(f, "would be {width} x {height} pixels: choose a coarser outline_resolution_m")
            }
            Self::BadResolution => write!(f, "outline_resolution_m and outline_width_m must be positive numbers"),
        }
    }
}

/// Largest grid side accepted (a 2 km harbour at 0.05 m/px).
const MAX_SIDE: usize = 40_000;

/// Rasterises the structures of a GeoJSON text into a mask on a north-up grid around them.
pub fn rasterise_geojson(text: &str, georef: Georeference, r: Rasterisation) -> Result<OverheadMap, OutlineProblem> {
    if !(r.resolution_m.is_finite() && r.resolution_m > 0.0 && r.line_width_m.is_finite() && r.line_width_m > 0.0) {
        return Err(OutlineProblem::BadResolution);
    }
    let doc: GeoJson = text.parse().map_err(|e: geojson::Error| OutlineProblem::NotGeoJson(e.to_string()))?;
    let mut areas = Vec::new();
    let to_ned = |p: &Position| {
        let s = p.as_slice();
        (s.len() >= 2 && s[0].is_finite() && s[1].is_finite()).then(|| georef.geodetic_to_ned(s[1], s[0]))
    };
    let mut collect = |g: &Geometry| collect_areas(&g.value, &to_ned, r.line_width_m, &mut areas);
    match &doc {
        GeoJson::Geometry(g) => collect(g),
        GeoJson::Feature(f) => f.geometry.iter().for_each(&mut collect),
        GeoJson::FeatureCollection(c) => c.features.iter().filter_map(|f| f.geometry.as_ref()).for_each(&mut collect),
    }
    if areas.is_empty() {
        return Err(OutlineProblem::NoStructure);
    }
    let (mut lo, mut hi) =
        (Point2::new(f64::INFINITY, f64::INFINITY), Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY));
    for p in areas.iter().flat_map(|a| a.rings.iter().flatten()) {
        lo = Point2::new(lo.x.min(p.x), lo.y.min(p.y));
        hi = Point2::new(hi.x.max(p.x), hi.y.max(p.y));
    }
    let m = r.margin_m.max(0.0);
    let (lo, hi) = (lo - Point2::new(m, m), hi + Point2::new(m, m));
    let res = r.resolution_m;
    let (width, height) = (((hi.y - lo.y) / res).ceil() as usize + 1, ((hi.x - lo.x) / res).ceil() as usize + 1);
    if width > MAX_SIDE || height > MAX_SIDE {
        return Err(OutlineProblem::TooLarge { width, height });
    }
    let transform = PixelTransform {
        origin: Point2::new(hi.x - 0.5 * res, lo.y + 0.5 * res),
        column_step: Point2::new(0.0, res),
        row_step: Point2::new(-res, 0.0),
    };
    let mut builder = MaskBuilder::new(georef, transform, width, height);
    let (mut row_cells, mut xs) = (vec![false; width], Vec::new());
    for row in 0..height {
        let north = transform.origin.x - res * row as f64;
        row_cells.iter_mut().for_each(|c| *c = false);
        for a in areas.iter().filter(|a| a.north.0 <= north && north <= a.north.1) {
            a.crossings(north, &mut xs);
            for span in xs.chunks_exact(2) {
                // Cells whose centres lie inside the span.
                let first = ((span[0] - transform.origin.y) / res).ceil().max(0.0) as usize;
                let last = ((span[1] - transform.origin.y) / res).floor();
                if last < 0.0 {
                    continue;
                }
                for c in row_cells.iter_mut().take((last as usize + 1).min(width)).skip(first) {
                    *c = true;
                }
            }
        }
        builder.push_row(row_cells.iter().map(|&s| if s { MaskClass::Structure } else { MaskClass::Water }));
    }
    Ok(builder.finish())
}

/// The areas a geometry covers: polygons as they are, lines and points widened to `width`.
fn collect_areas(g: &GeometryValue, to_ned: &dyn Fn(&Position) -> Option<Point2>, width: f64, out: &mut Vec<Area>) {
    let line = |coords: &[Position], out: &mut Vec<Area>| {
        let pts: Vec<Point2> = coords.iter().filter_map(to_ned).collect();
        for w in pts.windows(2) {
            out.extend(Area::new(vec![segment_quad(w[0], w[1], width)]));
        }
        for p in &pts {
            out.extend(Area::new(vec![disc(*p, width)]));
        }
    };
    let polygon = |rings: &[Vec<Position>], out: &mut Vec<Area>| {
        out.extend(Area::new(rings.iter().map(|r| r.iter().filter_map(to_ned).collect()).collect()));
    };
    match g {
        GeometryValue::Point { coordinates } => {
            out.extend(to_ned(coordinates).and_then(|p| Area::new(vec![disc(p, width)])))
        }
        GeometryValue::MultiPoint { coordinates } => {
            out.extend(coordinates.iter().filter_map(to_ned).filter_map(|p| Area::new(vec![disc(p, width)])))
        }
        GeometryValue::LineString { coordinates } => line(coordinates, out),
        GeometryValue::MultiLineString { coordinates } => coordinates.iter().for_each(|l| line(l, out)),
        GeometryValue::Polygon { coordinates } => polygon(coordinates, out),
        GeometryValue::MultiPolygon { coordinates } => coordinates.iter().for_each(|p| polygon(p, out)),
        GeometryValue::GeometryCollection { geometries } => {
            geometries.iter().for_each(|g| collect_areas(&g.value, to_ned, width, out))
        }
    }
}

/// The rectangle `width` wide around the segment `a`-`b`.
fn segment_quad(a: Point2, b: Point2, width: f64) -> Vec<Point2> {
    let d = b - a;
    let len = d.norm();
    if len == 0.0 {
        return Vec::new();
    }
    let n = Point2::new(-d.y, d.x).scale(0.5 * width / len);
    vec![a + n, b + n, b - n, a - n]
}

/// A 16-gon of diameter `width` around `p` (round joints and pilings).
fn disc(p: Point2, width: f64) -> Vec<Point2> {
    (0..16)
        .map(|i| p + Point2::new((TAU * i as f64 / 16.0).cos(), (TAU * i as f64 / 16.0).sin()).scale(0.5 * width))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn georef() -> Georeference {
        Georeference { latitude_deg: 43.0, longitude_deg: 5.0, x_axis_heading_deg: 0.0 }
    }

    fn lonlat(north: f64, east: f64) -> [f64; 2] {
        let (lat, lon) = georef().ned_to_geodetic(Point2::new(north, east));
        [lon, lat]
    }

    fn raster() -> Rasterisation {
        Rasterisation { resolution_m: 0.1, line_width_m: 1.0, margin_m: 5.0 }
    }

    #[test]
    fn a_pier_with_a_hole_a_quay_line_and_a_piling_land_where_they_are() {
        // A 30 x 4 m pier (north 0..30, east 0..4) with a 1 m square well at north 10..11, a
        // quay wall as a line along east = 20 from north 0 to 30, and a piling at (15, 10).
        let pier = [lonlat(0.0, 0.0), lonlat(0.0, 4.0), lonlat(30.0, 4.0), lonlat(30.0, 0.0), lonlat(0.0, 0.0)];
        let well = [lonlat(10.0, 1.5), lonlat(10.0, 2.5), lonlat(11.0, 2.5), lonlat(11.0, 1.5), lonlat(10.0, 1.5)];
        let text = format!(
            r#"{{"type": "FeatureCollection", "features": [
              {{"type": "Feature", "properties": {{"man_made": "pier"}},
                "geometry": {{"type": "Polygon", "coordinates": [{:?}, {:?}]}}}},
              {{"type": "Feature", "properties": {{"man_made": "quay"}},
                "geometry": {{"type": "LineString", "coordinates": [{:?}, {:?}]}}}},
              {{"type": "Feature", "properties": {{"man_made": "pile"}},
                "geometry": {{"type": "Point", "coordinates": {:?}}}}},
              {{"type": "Feature", "properties": {{}}, "geometry": null}}
            ]}}"#,
            pier,
            well,
            lonlat(0.0, 20.0),
            lonlat(30.0, 20.0),
            lonlat(15.0, 10.0)
        );
        let map = rasterise_geojson(&text, georef(), raster()).unwrap();
        let at = |n: f64, e: f64| map.structure_at(Point2::new(n, e));
        assert!(at(5.0, 2.0) && at(29.8, 3.8) && at(0.2, 0.2), "inside the pier");
        assert!(!at(10.5, 2.0), "the well is water");
        assert!(!at(5.0, 4.3) && !at(-0.3, 2.0), "beside the pier");
        assert!(at(15.0, 20.0) && at(15.0, 20.4) && !at(15.0, 20.7), "the quay line is 1 m wide");
        assert!(at(15.0, 10.0) && !at(15.0, 10.7), "the piling");
        assert!(!at(15.0, 15.0));
        assert!(map.contains(Point2::new(-4.5, -4.5)), "the margin is on the map");
        assert!(map.transform.resolution() > 0.099 && map.transform.resolution() < 0.101);
    }

    #[test]
    fn bad_outlines_say_what_is_wrong() {
        assert!(matches!(rasterise_geojson("{", georef(), raster()), Err(OutlineProblem::NotGeoJson(_))));
        let empty = r#"{"type": "FeatureCollection", "features": []}"#;
        assert_eq!(rasterise_geojson(empty, georef(), raster()).err(), Some(OutlineProblem::NoStructure));
        let far =
            format!(r#"{{"type": "LineString", "coordinates": [{:?}, {:?}]}}"#, lonlat(0.0, 0.0), lonlat(0.0, 9000.0));
        assert!(matches!(rasterise_geojson(&far, georef(), raster()), Err(OutlineProblem::TooLarge { .. })));
        let zero = Rasterisation { resolution_m: 0.0, ..raster() };
        assert_eq!(rasterise_geojson(empty, georef(), zero).err(), Some(OutlineProblem::BadResolution));
    }
}
