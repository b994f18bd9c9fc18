//! The world file format (version 1): a harbour in local metres, hand-writable TOML.
//!
//! ```toml
//! format = "oislam-world"
//! version = 1
//! name = "my-harbour"
//! description = "free text"
//!
//! [georef]                      # where local (0, 0) is; local x points x_axis_heading_deg
//! latitude_deg = 40.7           # clockwise from true north, local y 90 deg clockwise from x
//! longitude_deg = -74.0
//! x_axis_heading_deg = 0.0
//!
//! [extent]                      # the area the overhead image covers, local metres
//! min = [-10.0, -10.0]
//! max = [120.0, 90.0]
//!
//! [seafloor]                    # "flat" (depth_m) or "plane" (depth_m at the origin and a
//! kind = "flat"                 # gradient: metres of extra depth per metre along x and y)
//! depth_m = 8.0
//!
//! [[objects]]
//! id = "pier-1"
//! class = "structure"           # "structure" (static) or "vessel" (moves between image and mission)
//! kind = "pier"                 # seawall, quay, pier, finger-dock, piling, breakwater, boat, ship, ...
//! height_m = 1.5                # top of the above-water part above the surface
//! # draft_m = 1.2               # depth reached by the underwater part; absent = to the seafloor
//! reflectivity = 1.0            # scales the acoustic echo strength (0..=4)
//! above_water = [{ polygon = [[0.0, 0.0], [30.0, 0.0], [30.0, 2.5], [0.0, 2.5]] }]
//! underwater = [{ circle = { center = [1.0, 0.3], radius = 0.2 } }]
//! # Vessels only: present when the overhead image was taken / when the mission runs.
//! # in_overhead_image = true
//! # in_mission = true
//! ```
//!
//! The above-water outline is what an overhead camera sees; the underwater outline is what
//! reflects sound. They differ in general (a pier deck over its pilings).

use crate::geometry::{Point2, Shape};
use crate::overhead::Georeference;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use thiserror::Error;

pub const WORLD_FORMAT: &str = "oislam-world";
pub const WORLD_VERSION: u32 = 1;

#[derive(Debug, Error)]
pub enum WorldError {
    #[error("{path}: cannot read: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: {place}: {message}")]
    Invalid { path: PathBuf, place: String, message: String },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectClass {
    /// Static: seawalls, piers, docks, pilings, quay walls, breakwaters.
    Structure,
    /// Dynamic: moored boats and ships.
    Vessel,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Seafloor {
    Flat { depth_m: f64 },
    Plane { depth_m: f64, gradient: Point2 },
}

impl Seafloor {
    /// Water depth (positive down) at a local point.
    pub fn depth_at(&self, p: Point2) -> f64 {
        match *self {
            Seafloor::Flat { depth_m } => depth_m,
            Seafloor::Plane { depth_m, gradient } => (depth_m + gradient.dot(p)).max(0.1),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Extent {
    pub min: Point2,
    pub max: Point2,
}

impl Extent {
    pub fn contains(&self, p: Point2) -> bool {
        p.x >= self.min.x && p.x <= self.max.x && p.y >= self.min.y && p.y <= self.max.y
    }
}

fn default_height() -> f64 {
    1.0
}
fn default_reflectivity() -> f64 {
    1.0
}
fn is_one(v: &f64) -> bool {
    *v == 1.0
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldObject {
    pub id: String,
    pub class: ObjectClass,
    pub kind: String,
    #[serde(default = "default_height")]
    pub height_m: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub draft_m: Option<f64>,
    #[serde(default = "default_reflectivity", skip_serializing_if = "is_one")]
    pub reflectivity: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub in_overhead_image: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub in_mission: Option<bool>,
    #[serde(default)]
    pub above_water: Vec<Shape>,
    #[serde(default)]
    pub underwater: Vec<Shape>,
}

impl WorldObject {
    /// Static structure with outlines above and under water; `draft` None reaches the seafloor.
    pub fn structure(
        id: String,
        kind: &str,
        height_m: f64,
        above_water: Vec<Shape>,
        underwater: Vec<Shape>,
        draft_m: Option<f64>,
    ) -> Self {
        Self {
            id,
            class: ObjectClass::Structure,
            kind: kind.into(),
            height_m,
            draft_m,
            reflectivity: 1.0,
            in_overhead_image: None,
            in_mission: None,
            above_water,
            underwater,
        }
    }

    /// Whether the overhead camera saw it (static structure always).
    pub fn in_overhead_image(&self) -> bool {
        self.class == ObjectClass::Structure || self.in_overhead_image.unwrap_or(true)
    }
    /// Whether it is there while the mission runs (static structure always).
    pub fn in_mission(&self) -> bool {
        self.class == ObjectClass::Structure || self.in_mission.unwrap_or(true)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct World {
    pub format: String,
    pub version: u32,
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// The world this one is a later day of (same layout): trajectories planned for it fly here.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub based_on: Option<String>,
    pub georef: Georeference,
    pub extent: Extent,
    pub seafloor: Seafloor,
    #[serde(default)]
    pub objects: Vec<WorldObject>,
}

impl World {
    pub fn load(path: &Path) -> Result<World, WorldError> {
        let text = std::fs::read_to_string(path).map_err(|source| WorldError::Io { path: path.into(), source })?;
        Self::parse(&text, path)
    }

    /// Parses and validates; `path` only names the source in errors.
    pub fn parse(text: &str, path: &Path) -> Result<World, WorldError> {
        let world: World =
            toml::from_str(text).map_err(|e| WorldError::Parse { path: path.into(), message: e.to_string() })?;
        world.validate().map_err(|(place, message)| WorldError::Invalid { path: path.into(), place, message })?;
        Ok(world)
    }

    pub fn to_toml(&self) -> String {
        let body = toml::to_string(self).expect("worlds serialise");
        format!("# oislam world file, format version {WORLD_VERSION}: see src/sim/world.rs for the schema.\n{body}")
    }

    /// Checks everything serde cannot: (place, message) of the first problem.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let err = |place: &str, m: String| Err((place.to_string(), m));
        if self.format != WORLD_FORMAT {
            return err("format", format!("is {:?}, expected {WORLD_FORMAT:?}", self.format));
        }
        if self.version != WORLD_VERSION {
            return err(
                "version",
                format!("{} is not supported (this build reads version {WORLD_VERSION})", self.version),
            );
        }
        if !self.georef.is_valid() {
            return err("georef", "latitude must be within +-84 deg (UTM), longitude within +-180".into());
        }
        let e = &self.extent;
        if !(e.min.is_finite() && e.max.is_finite() && e.max.x > e.min.x && e.max.y > e.min.y) {
            return err("extent", "max must be greater than min on both axes".into());
        }
        // 0.5 km^2 is 50 M pixels of overhead image at the default 0.1 m/pixel.
        if (e.max.x - e.min.x) * (e.max.y - e.min.y) > 0.5e6 {
            return err("extent", "covers more than 0.5 km^2; split the harbour".into());
        }
        let depth = match self.seafloor {
            Seafloor::Flat { depth_m } | Seafloor::Plane { depth_m, .. } => depth_m,
        };
        if !(depth.is_finite() && depth > 0.0 && depth < 1000.0) {
            return err("seafloor.depth_m", format!("{depth} is not a depth in (0, 1000) m"));
        }
        if let Seafloor::Plane { gradient, .. } = self.seafloor
            && !(gradient.is_finite() && gradient.norm() < 1.0)
        {
            return err("seafloor.gradient", "must be finite and below 1 m/m".into());
        }
        let mut ids = std::collections::HashSet::new();
        for (i, o) in self.objects.iter().enumerate() {
            let place = format!("objects[{i}] (id {:?})", o.id);
            if !ids.insert(o.id.as_str()) {
                return err(&place, "duplicate id".into());
            }
            if o.above_water.is_empty() && o.underwater.is_empty() {
                return err(&place, "has neither an above_water nor an underwater outline".into());
            }
            if !(o.height_m.is_finite() && (0.0..=60.0).contains(&o.height_m)) {
                return err(&place, format!("height_m {} is not in 0..=60", o.height_m));
            }
            if let Some(d) = o.draft_m
                && !(d.is_finite() && d > 0.0)
            {
                return err(&place, format!("draft_m {d} must be positive"));
            }
            if !(o.reflectivity.is_finite() && (0.0..=4.0).contains(&o.reflectivity)) {
                return err(&place, format!("reflectivity {} is not in 0..=4", o.reflectivity));
            }
            if o.class == ObjectClass::Structure && (o.in_overhead_image.is_some() || o.in_mission.is_some()) {
                return err(&place, "in_overhead_image / in_mission are for vessels; structure is static".into());
            }
            for (list, shapes) in [("above_water", &o.above_water), ("underwater", &o.underwater)] {
                for (j, s) in shapes.iter().enumerate() {
                    if let Err(m) = check_shape(s) {
                        return err(&format!("{place}.{list}[{j}]"), m);
                    }
                }
            }
        }
        Ok(())
    }

    /// Objects present during the mission.
    pub fn mission_objects(&self) -> impl Iterator<Item = &WorldObject> {
        self.objects.iter().filter(|o| o.in_mission())
    }

    /// Distance from a local point to the nearest outline (above or under water) of anything
    /// present in the mission: what a vehicle must keep clear of.
    pub fn clearance(&self, p: Point2) -> f64 {
        self.mission_objects()
            .flat_map(|o| o.above_water.iter().chain(&o.underwater))
            .map(|s| s.distance(p))
            .fold(f64::INFINITY, f64::min)
    }
}

fn check_shape(s: &Shape) -> Result<(), String> {
    if !s.is_finite() {
        return Err("has a non-finite coordinate".into());
    }
    match s {
        Shape::Circle(c) if c.radius <= 0.0 => Err(format!("circle radius {} must be positive", c.radius)),
        Shape::Polygon(p) if p.vertices.len() < 3 => {
            Err(format!("polygon has {} vertices; needs at least 3", p.vertices.len()))
        }
        Shape::Polygon(p) if p.signed_area().abs() < 1e-6 => Err("polygon has no area".into()),
        Shape::Polygon(p) if p.is_self_intersecting() => Err("polygon crosses itself".into()),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"
format = "oislam-world"
version = 1
name = "t"
[georef]
latitude_deg = 40.0
longitude_deg = -74.0
[extent]
min = [0.0, 0.0]
max = [50.0, 50.0]
[seafloor]
kind = "flat"
depth_m = 6.0
[[objects]]
id = "wall"
class = "structure"
kind = "seawall"
underwater = [{ polygon = [[0.0, 0.0], [50.0, 0.0], [50.0, 2.0], [0.0, 2.0]] }]
"#;

    #[test]
    fn minimal_world_parses_and_round_trips() {
        let w = World::parse(MINIMAL, Path::new("t.toml")).unwrap();
        assert_eq!(w.objects.len(), 1);
        let again = World::parse(&w.to_toml(), Path::new("again.toml")).unwrap();
        assert_eq!(w, again);
    }

    #[test]
    fn errors_name_the_file_and_the_place() {
        let bad = MINIMAL.replace("[50.0, 2.0], [0.0, 2.0]", "[50.0, 2.0]").replace("[50.0, 0.0], ", "");
        let e = World::parse(&bad, Path::new("harbour.toml")).unwrap_err().to_string();
        assert!(e.contains("harbour.toml") && e.contains("objects[0]") && e.contains("underwater[0]"), "{e}");
        let e = World::parse(&MINIMAL.replace("depth_m = 6.0", "depth_m = 6.0\nfoo = 1"), Path::new("x.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("x.toml") && e.contains("foo") && e.contains("line"), "{e}");
        let e = World::parse(&MINIMAL.replace("version = 1", "version = 7"), Path::new("v.toml")).unwrap_err();
        assert!(e.to_string().contains("version"), "{e}");
        let e = World::parse(
            &MINIMAL.replace("kind = \"seawall\"", "kind = \"seawall\"\nin_mission = false"),
            Path::new("s.toml"),
        )
        .unwrap_err();
        assert!(e.to_string().contains("vessels"), "{e}");
    }
}
