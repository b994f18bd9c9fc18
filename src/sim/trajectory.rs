//! Planned vehicle paths: waypoints at a fixed depth and speed. Named trajectories are built
//! in; others come from a TOML file:
//!
//! ```toml
//! format = "oislam-trajectory"
//! version = 1
//! name = "my-survey"
//! world = "val-marina"        # optional: the world it was planned for
//! depth_m = 2.0
//! speed_mps = 0.5             # 0.3 to 1.0
//! loops = 1                   # repeat the waypoint list (closed loops return to the start)
//! closed = false
//! waypoints = [[10.0, 60.0], [150.0, 60.0]]   # local metres of the world
//! ```

use super::world::World;
use crate::geometry::Point2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;
use thiserror::Error;

pub const NAMED_TRAJECTORIES: [&str; 4] = ["fly-through-lr", "fly-through-rl", "long-distance", "random"];

#[derive(Debug, Error)]
pub enum TrajectoryError {
    #[error("unknown trajectory {0:?}: not a file and not one of {names}", names = NAMED_TRAJECTORIES.join(", "))]
    Unknown(String),
    #[error("trajectory {name:?} is planned for world {planned:?}, not {got:?}")]
    WrongWorld { name: String, planned: String, got: String },
    #[error("{path}: {message}")]
    File { path: String, message: String },
    #[error("no collision-free random trajectory found in world {0:?}")]
    NoRandomPath(String),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Trajectory {
    pub format: String,
    pub version: u32,
    pub name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub world: Option<String>,
    pub depth_m: f64,
    pub speed_mps: f64,
    #[serde(default = "one")]
    pub loops: u32,
    #[serde(default)]
    pub closed: bool,
    pub waypoints: Vec<Point2>,
}

fn one() -> u32 {
    1
}

impl Trajectory {
    fn new(name: &str, world: &str, depth: f64, speed: f64, loops: u32, closed: bool, waypoints: Vec<Point2>) -> Self {
        Self { world: Some(world.into()), loops, closed, ..Self::through(name, depth, speed, waypoints) }
    }

    /// An open path through `waypoints`, flown once, for any world.
    pub fn through(name: &str, depth: f64, speed: f64, waypoints: Vec<Point2>) -> Self {
        Self {
            format: "oislam-trajectory".into(),
            version: 1,
            name: name.into(),
            world: None,
            depth_m: depth,
            speed_mps: speed,
            loops: 1,
            closed: false,
            waypoints,
        }
    }

    /// The full list of waypoints to fly, loops unrolled.
    pub fn route(&self) -> Vec<Point2> {
        let mut r = Vec::new();
        for _ in 0..self.loops.max(1) {
            r.extend(&self.waypoints);
        }
        if self.closed
            && let Some(&first) = self.waypoints.first()
        {
            r.push(first);
        }
        r
    }

    pub fn length(&self) -> f64 {
        self.route().windows(2).map(|w| w[0].distance(w[1])).sum()
    }

    fn validate(&self) -> Result<(), String> {
        if self.format != "oislam-trajectory" || self.version != 1 {
            return Err(format!("format {:?} version {} is not oislam-trajectory 1", self.format, self.version));
        }
        if !(0.3..=1.0).contains(&self.speed_mps) {
            return Err(format!("speed_mps {} is outside 0.3..=1.0", self.speed_mps));
        }
        if !(0.2..=100.0).contains(&self.depth_m) {
            return Err(format!("depth_m {} is outside 0.2..=100", self.depth_m));
        }
        if self.waypoints.len() < 2 || self.waypoints.iter().any(|p| !p.is_finite()) {
            return Err("needs at least two finite waypoints".into());
        }
        Ok(())
    }
}

/// A named trajectory or a trajectory file, for `world`. `random` draws a collision-free path
/// from `seed`.
pub fn resolve_trajectory(arg: &str, world: &World, seed: u64) -> Result<Trajectory, TrajectoryError> {
    let t = match arg {
        "fly-through-lr" => fly_through(false),
        "fly-through-rl" => fly_through(true),
        "long-distance" => long_distance(),
        "random" => random_trajectory(world, seed, 300.0)?,
        _ => {
            let path = Path::new(arg);
            if !path.exists() {
                return Err(TrajectoryError::Unknown(arg.into()));
            }
            let file = |message: String| TrajectoryError::File { path: arg.into(), message };
            let text = std::fs::read_to_string(path).map_err(|e| file(e.to_string()))?;
            let t: Trajectory = toml::from_str(&text).map_err(|e| file(e.to_string()))?;
            t.validate().map_err(file)?;
            t
        }
    };
    if let Some(planned) = &t.world
        && *planned != world.name
        && world.based_on.as_ref() != Some(planned)
    {
        return Err(TrajectoryError::WrongWorld { name: t.name, planned: planned.clone(), got: world.name.clone() });
    }
    Ok(t)
}

/// Transit `val-marina` from west to east along its fairway, turning up the channels between
/// piers, so that the sonar sees nearly every pier, finger and boat. `reverse` flies the other
/// way (east to west) up a different channel.
fn fly_through(reverse: bool) -> Trajectory {
    let lr = [
        (8.0, 62.0),
        (30.0, 52.0),
        (47.0, 46.0),
        (47.0, 14.0),
        (51.0, 14.0),
        (51.0, 46.0),
        (70.0, 50.0),
        (86.0, 48.0),
        (104.0, 50.0),
        (120.0, 46.0),
        (120.0, 16.0),
        (124.0, 16.0),
        (124.0, 46.0),
        (145.0, 52.0),
        (158.0, 58.0),
    ];
    let rl = [
        (158.0, 64.0),
        (140.0, 56.0),
        (105.0, 52.0),
        (88.0, 46.0),
        (88.0, 16.0),
        (84.0, 16.0),
        (84.0, 46.0),
        (66.0, 52.0),
        (30.0, 56.0),
        (8.0, 64.0),
    ];
    let (name, pts): (&str, &[(f64, f64)]) = if reverse { ("fly-through-rl", &rl) } else { ("fly-through-lr", &lr) };
    let w = pts.iter().map(|&(x, y)| Point2::new(x, y)).collect();
    Trajectory::new(name, "val-marina", 2.0, 0.5, 1, false, w)
}

/// Ten laps of a 90 x 45 m rectangle (270 m) around the mole of `val-loop`: 2.7 km.
fn long_distance() -> Trajectory {
    let w =
        [(25.0, 28.0), (115.0, 28.0), (115.0, 73.0), (25.0, 73.0)].iter().map(|&(x, y)| Point2::new(x, y)).collect();
    Trajectory::new("long-distance", "val-loop", 2.0, 0.6, 10, true, w)
}

/// Random waypoints in open water, every leg at least `clearance` metres from anything present
/// in the mission, totalling about `length` metres. Deterministic in `seed`.
pub fn random_trajectory(world: &World, seed: u64, length: f64) -> Result<Trajectory, TrajectoryError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let clearance = 3.0;
    let e = world.extent;
    let sample = |rng: &mut ChaCha8Rng| {
        Point2::new(
            e.min.x + (e.max.x - e.min.x) * rng.random::<f64>(),
            e.min.y + (e.max.y - e.min.y) * rng.random::<f64>(),
        )
    };
    let leg_clear = |a: Point2, b: Point2| {
        let n = (a.distance(b) / 0.5).ceil() as usize;
        (0..=n).all(|i| {
            let p = a + (b - a).scale(i as f64 / n.max(1) as f64);
            e.contains(p) && world.clearance(p) >= clearance
        })
    };
    let start = (0..5000).map(|_| sample(&mut rng)).find(|p| e.contains(*p) && world.clearance(*p) >= clearance + 2.0);
    let Some(start) = start else { return Err(TrajectoryError::NoRandomPath(world.name.clone())) };
    let mut w = vec![start];
    let mut total = 0.0;
    let mut tries = 0;
    while total < length && tries < 20_000 {
        tries += 1;
        let last = *w.last().expect("start");
        let q = sample(&mut rng);
        let d = last.distance(q);
        if !(8.0..=40.0).contains(&d) || !leg_clear(last, q) {
            continue;
        }
        w.push(q);
        total += d;
    }
    if w.len() < 2 {
        return Err(TrajectoryError::NoRandomPath(world.name.clone()));
    }
    let speed = 0.3 + 0.7 * rng.random::<f64>();
    Ok(Trajectory::new("random", &world.name, 1.5 + 2.0 * rng.random::<f64>(), speed, 1, false, w))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::builtin_world;

    fn min_clearance(world: &World, t: &Trajectory) -> f64 {
        t.route()
            .windows(2)
            .flat_map(|w| {
                let n = (w[0].distance(w[1]) / 0.5).ceil() as usize;
                (0..=n).map(move |i| w[0] + (w[1] - w[0]).scale(i as f64 / n as f64))
            })
            .map(|p| world.clearance(p))
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn named_trajectories_fly_in_open_water() {
        for (name, world) in
            [("fly-through-lr", "val-marina"), ("fly-through-rl", "val-marina"), ("long-distance", "val-loop")]
        {
            let w = builtin_world(world).unwrap();
            let t = resolve_trajectory(name, &w, 0).unwrap();
            let c = min_clearance(&w, &t);
            assert!(c >= 3.0, "{name}: comes within {c:.2} m of structure");
        }
        let ld = resolve_trajectory("long-distance", &builtin_world("val-loop").unwrap(), 0).unwrap();
        assert!((ld.length() - 2700.0).abs() < 1.0, "{}", ld.length());
    }

    #[test]
    fn random_trajectories_are_collision_free_and_seeded() {
        for world in ["train-marina", "train-pier"] {
            let w = builtin_world(world).unwrap();
            let a = random_trajectory(&w, 5, 300.0).unwrap();
            assert_eq!(a, random_trajectory(&w, 5, 300.0).unwrap());
            assert_ne!(a, random_trajectory(&w, 6, 300.0).unwrap());
            assert!(min_clearance(&w, &a) >= 3.0);
            assert!(a.length() >= 300.0);
        }
    }

    #[test]
    fn unknown_names_and_wrong_worlds_are_clear_errors() {
        let w = builtin_world("val-loop").unwrap();
        let e = resolve_trajectory("fly-thru", &w, 0).unwrap_err().to_string();
        assert!(e.contains("fly-thru") && e.contains("fly-through-lr"), "{e}");
        let e = resolve_trajectory("fly-through-lr", &w, 0).unwrap_err().to_string();
        assert!(e.contains("val-marina") && e.contains("val-loop"), "{e}");
    }
}
