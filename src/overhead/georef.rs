//! Geodesy for one harbour: local metres to NED, NED to latitude/longitude on WGS84 (local
//! tangent plane, exact to millimetres over kilometres), and UTM (Krueger series).

use crate::geometry::Point2;
use serde::{Deserialize, Serialize};

const WGS84_A: f64 = 6_378_137.0;
const WGS84_F: f64 = 1.0 / 298.257_223_563;

/// Where a harbour's local frame sits on the Earth. The local frame is metres with the `x` axis
/// pointing `x_axis_heading_deg` clockwise from true north and `y` 90 deg clockwise from `x`
/// (a rotated NED frame); its origin is the EKF origin.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Georeference {
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    #[serde(default)]
    pub x_axis_heading_deg: f64,
}

impl Georeference {
    pub fn is_valid(&self) -> bool {
        (-84.0..=84.0).contains(&self.latitude_deg)
            && (-180.0..=180.0).contains(&self.longitude_deg)
            && self.x_axis_heading_deg.is_finite()
    }

    /// Local metres to NED metres (north, east) from the origin.
    pub fn local_to_ned(&self, p: Point2) -> Point2 {
        p.rotate(self.x_axis_heading_deg.to_radians())
    }

    pub fn ned_to_local(&self, p: Point2) -> Point2 {
        p.rotate(-self.x_axis_heading_deg.to_radians())
    }

    /// Meridional and prime-vertical radii of curvature at the origin.
    fn radii(&self) -> (f64, f64) {
        let e2 = WGS84_F * (2.0 - WGS84_F);
        let s = self.latitude_deg.to_radians().sin();
        let w = (1.0 - e2 * s * s).sqrt();
        (WGS84_A * (1.0 - e2) / (w * w * w), WGS84_A / w)
    }

    /// NED metres to (latitude, longitude) in degrees.
    pub fn ned_to_geodetic(&self, ned: Point2) -> (f64, f64) {
        let (m, n) = self.radii();
        let lat = self.latitude_deg + (ned.x / m).to_degrees();
        let lon = self.longitude_deg + (ned.y / (n * self.latitude_deg.to_radians().cos())).to_degrees();
        (lat, lon)
    }

    pub fn geodetic_to_ned(&self, lat: f64, lon: f64) -> Point2 {
        let (m, n) = self.radii();
        Point2::new(
            (lat - self.latitude_deg).to_radians() * m,
            (lon - self.longitude_deg).to_radians() * n * self.latitude_deg.to_radians().cos(),
        )
    }
}

/// A position in the Universal Transverse Mercator grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UtmCoordinate {
    pub zone: u8,
    pub north: bool,
    pub easting: f64,
    pub northing: f64,
}

impl UtmCoordinate {
    pub fn epsg(&self) -> u32 {
        if self.north { 32600 + self.zone as u32 } else { 32700 + self.zone as u32 }
    }

    /// ESRI/OGC WKT of this zone's projected CRS (what a `.prj` file holds).
    pub fn wkt(&self) -> String {
        let cm = self.zone as f64 * 6.0 - 183.0;
        let hemi = if self.north { 'N' } else { 'S' };
        let fnorth = if self.north { 0 } else { 10_000_000 };
        format!(
            "PROJCS[\"WGS 84 / UTM zone {z}{hemi}\",GEOGCS[\"WGS 84\",DATUM[\"WGS_1984\",SPHEROID[\"WGS 84\",6378137,298.257223563]],\
PRIMEM[\"Greenwich\",0],UNIT[\"degree\",0.0174532925199433]],PROJECTION[\"Transverse_Mercator\"],\
PARAMETER[\"latitude_of_origin\",0],PARAMETER[\"central_meridian\",{cm}],PARAMETER[\"scale_factor\",0.9996],\
PARAMETER[\"false_easting\",500000],PARAMETER[\"false_northing\",{fnorth}],UNIT[\"metre\",1],AUTHORITY[\"EPSG\",\"{epsg}\"]]",
            z = self.zone,
            epsg = self.epsg()
        )
    }
}

/// Latitude/longitude (degrees, WGS84) to UTM in the zone of `zone_of` (so that one image stays
/// in one zone). Krueger's series to third order: sub-millimetre within a zone.
pub fn utm_forward(lat: f64, lon: f64, zone: u8, north: bool) -> UtmCoordinate {
    let n = WGS84_F / (2.0 - WGS84_F);
    let a_big = WGS84_A / (1.0 + n) * (1.0 + n * n / 4.0 + n.powi(4) / 64.0);
    let alpha = [
        n / 2.0 - 2.0 * n * n / 3.0 + 5.0 * n.powi(3) / 16.0,
        13.0 * n * n / 48.0 - 3.0 * n.powi(3) / 5.0,
        61.0 * n.powi(3) / 240.0,
    ];
    let e = 2.0 * n.sqrt() / (1.0 + n);
    let phi = lat.to_radians();
    let dlam = (lon - (zone as f64 * 6.0 - 183.0)).to_radians();
    let t = (phi.sin().atanh() - e * (e * phi.sin()).atanh()).sinh();
    let xi = t.atan2(dlam.cos());
    let eta = (dlam.sin() / (1.0 + t * t).sqrt()).atanh();
    let (mut x, mut y) = (eta, xi);
    for (j, a) in alpha.iter().enumerate() {
        let k = 2.0 * (j + 1) as f64;
        x += a * (k * xi).cos() * (k * eta).sinh();
        y += a * (k * xi).sin() * (k * eta).cosh();
    }
    const K0: f64 = 0.9996;
    UtmCoordinate {
        zone,
        north,
        easting: 500_000.0 + K0 * a_big * x,
        northing: if north { 0.0 } else { 10_000_000.0 } + K0 * a_big * y,
    }
}

/// The standard zone of a longitude (no Norway/Svalbard exceptions).
pub fn utm_zone(lon: f64) -> u8 {
    (((lon + 180.0) / 6.0).floor() as i64).clamp(0, 59) as u8 + 1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utm_known_values() {
        // On the equator at a central meridian.
        let u = utm_forward(0.0, 3.0, 31, true);
        assert!((u.easting - 500_000.0).abs() < 1e-6 && u.northing.abs() < 1e-6);
        // Meridian arc to 45 deg on WGS84 is 4,984,944.378 m; scaled by k0.
        let u = utm_forward(45.0, -75.0, 18, true);
        assert!((u.northing - 0.9996 * 4_984_944.378).abs() < 0.01, "{}", u.northing);
        assert_eq!(utm_zone(-74.02), 18);
    }

    #[test]
    fn tangent_plane_round_trip() {
        let g = Georeference { latitude_deg: 40.7, longitude_deg: -74.0, x_axis_heading_deg: 30.0 };
        let p = Point2::new(123.0, -45.0);
        let (lat, lon) = g.ned_to_geodetic(g.local_to_ned(p));
        let back = g.ned_to_local(g.geodetic_to_ned(lat, lon));
        assert!(back.distance(p) < 1e-9);
    }
}
