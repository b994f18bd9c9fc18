//! The named built-in worlds and how a `--world` argument is resolved.

use super::generate;
use super::world::{World, WorldError};
use crate::overhead::Georeference;
use std::path::Path;

/// Built-in world names: two training harbours, a fly-through validation marina and the same
/// marina on a later day (boats moved, finger docks on pilings), and a loop harbour for the
/// 2.7 km long-distance mission. Each also ships as `src/sim/worlds/<name>.toml`.
pub const BUILTIN_WORLDS: [&str; 5] = ["train-marina", "train-pier", "val-marina", "val-marina-changed", "val-loop"];

pub fn builtin_world(name: &str) -> Option<World> {
    // Georeferences in the New York harbour area; the local x axis points roughly east.
    let g = |lat: f64, lon: f64, heading: f64| Georeference {
        latitude_deg: lat,
        longitude_deg: lon,
        x_axis_heading_deg: heading,
    };
    Some(match name {
        "train-marina" => generate::marina(name, 11, g(40.7445, -74.0270, 90.0), 150.0, 90.0, 3),
        "train-pier" => generate::ship_pier(name, 12, g(40.7010, -74.0150, 100.0)),
        "val-marina" => generate::marina(name, 13, g(40.7460, -74.0255, 75.0), 170.0, 95.0, 4),
        "val-marina-changed" => generate::changed_since_image(&builtin_world("val-marina")?, name, 15),
        "val-loop" => generate::loop_harbour(name, 14, g(40.6890, -74.0420, 90.0)),
        _ => return None,
    })
}

/// A built-in name or the path of a world file.
pub fn resolve_world(arg: &str) -> Result<World, WorldError> {
    if let Some(w) = builtin_world(arg) {
        return Ok(w);
    }
    let path = Path::new(arg);
    if !path.exists() {
        return Err(WorldError::Invalid {
            path: path.into(),
            place: "--world".into(),
            message: format!("no such file, and not a built-in world ({})", BUILTIN_WORLDS.join(", ")),
        });
    }
    World::load(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_validate_and_are_deterministic() {
        for name in BUILTIN_WORLDS {
            let w = builtin_world(name).unwrap();
            w.validate().unwrap_or_else(|e| panic!("{name}: {e:?}"));
            assert_eq!(w, builtin_world(name).unwrap());
            let reflectors: usize = w.objects.iter().map(|o| o.underwater.len()).sum();
            assert!(reflectors > 20, "{name} has {reflectors} underwater outlines");
        }
    }
}
