//! Procedural harbours from a seed: marinas (seawalls, piers on pilings, floating finger docks,
//! moored boats), ship piers (a wide pier on a piling grid with a ship alongside), and clutter
//! (isolated pilings, dolphins). The same seed always gives the same world.
//!
//! Layout convention of generated worlds: the shore runs along local `x` at `y = 0`, the basin
//! extends to positive `y` (away from the shore).

use super::world::{Extent, ObjectClass, Seafloor, WORLD_FORMAT, WORLD_VERSION, World, WorldObject};
use crate::geometry::{Circle, Point2, Polygon, Pose2, Shape};
use crate::overhead::Georeference;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// What kind of harbour to generate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HarbourKind {
    Marina,
    ShipPier,
}

struct Builder {
    rng: ChaCha8Rng,
    objects: Vec<WorldObject>,
}

fn rect(x0: f64, y0: f64, x1: f64, y1: f64) -> Shape {
    Shape::Polygon(Polygon::from_corners(x0, y0, x1, y1))
}

fn circle(x: f64, y: f64, r: f64) -> Shape {
    Shape::Circle(Circle { center: Point2::new(x, y), radius: r })
}

/// Waterline outline of a hull: a rectangle with a pointed bow, `length` along `heading`.
fn hull(center: Point2, length: f64, beam: f64, heading: f64) -> Polygon {
    let (hl, hb) = (length / 2.0, beam / 2.0);
    let bow = 0.3 * length;
    let pts = [(-hl, -hb), (hl - bow, -hb), (hl, 0.0), (hl - bow, hb), (-hl, hb)];
    Polygon::new(pts.iter().map(|&(x, y)| Point2::new(x, y).rotate(heading) + center).collect())
}

fn scaled(p: &Polygon, s: f64) -> Polygon {
    let n = p.vertices.len() as f64;
    let c = p.vertices.iter().fold(Point2::default(), |a, v| a + *v).scale(1.0 / n);
    Polygon::new(p.vertices.iter().map(|v| c + (*v - c).scale(s)).collect())
}

impl Builder {
    fn new(seed: u64) -> Self {
        Self { rng: ChaCha8Rng::seed_from_u64(seed), objects: Vec::new() }
    }

    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.rng.random::<f64>()
    }

    fn structure(
        &mut self,
        id: String,
        kind: &str,
        height: f64,
        above: Vec<Shape>,
        under: Vec<Shape>,
        draft: Option<f64>,
    ) {
        self.objects.push(WorldObject::structure(id, kind, height, above, under, draft));
    }

    /// Land behind a vertical seawall: seen overhead and reflecting sound on the same outline.
    fn land(&mut self, id: &str, s: Shape) {
        self.structure(id.into(), "seawall", 1.8, vec![s.clone()], vec![s], None);
    }

    fn piling(&mut self, id: String, x: f64, y: f64) {
        let r = self.uniform(0.15, 0.3);
        self.structure(id, "piling", 1.5, vec![circle(x, y, r + 0.05)], vec![circle(x, y, r)], None);
    }

    /// A hull of `length` x `beam` at `at` (centre and heading), drawing `draft` metres.
    fn vessel(&mut self, id: String, kind: &str, at: Pose2, length: f64, beam: f64, draft: f64) {
        let waterline = hull(at.translation(), length, beam, at.yaw);
        let deck = scaled(&waterline, 1.06);
        // Boats come and go between the day of the overhead image and the mission.
        let in_image = self.rng.random::<f64>() < 0.85;
        let in_mission = self.rng.random::<f64>() < 0.85;
        let height = self.uniform(1.2, 2.5) * (length / 10.0).sqrt();
        self.objects.push(WorldObject {
            id,
            class: ObjectClass::Vessel,
            kind: kind.into(),
            height_m: height,
            draft_m: Some(draft),
            reflectivity: 1.3,
            in_overhead_image: Some(in_image),
            in_mission: Some(in_mission),
            above_water: vec![Shape::Polygon(deck)],
            underwater: vec![Shape::Polygon(waterline)],
        });
    }

    /// A pier on two rows of pilings from the shore out to `y = length`, with floating finger
    /// docks on both sides and boats in some of the slips.
    fn pier_with_fingers(&mut self, name: &str, x: f64, length: f64) {
        let w = 3.0;
        let spacing = self.uniform(3.5, 4.5);
        let deck = rect(x - w / 2.0, 0.0, x + w / 2.0, length);
        let mut piles = Vec::new();
        let mut y = 1.0;
        while y < length - 0.5 {
            for side in [-1.0, 1.0] {
                piles.push(circle(x + side * (w / 2.0 - 0.35), y, 0.18));
            }
            y += spacing;
        }
        self.structure(name.to_string(), "pier", 1.2, vec![deck], piles, None);
        let slip = self.uniform(8.5, 10.0);
        let finger_len = self.uniform(8.0, 10.0);
        let mut k = 0;
        let mut yf = 8.0;
        while yf < length - 2.0 {
            for side in [-1.0, 1.0] {
                let x0 = x + side * w / 2.0;
                let x1 = x0 + side * finger_len;
                let f = rect(x0.min(x1), yf - 0.5, x0.max(x1), yf + 0.5);
                self.structure(format!("{name}-finger-{k}"), "finger-dock", 0.5, vec![f.clone()], vec![f], Some(0.5));
                self.piling(format!("{name}-finger-{k}-pile"), x1, yf);
                // A boat in the slip on the far side of this finger (towards larger y).
                if yf + slip < length && self.rng.random::<f64>() < 0.75 {
                    let len = self.uniform(6.5, finger_len.min(11.0));
                    let beam = self.uniform(2.6, 3.6).min(slip - 3.5);
                    let cx = x0 + side * (len / 2.0 + 0.6);
                    let cy = yf + 0.5 + 0.6 + beam / 2.0;
                    let heading = if side < 0.0 { std::f64::consts::PI } else { 0.0 };
                    // Bow points away from the pier, as boats moor bow-out or bow-in at random.
                    let heading = if self.rng.random::<bool>() { heading } else { heading + std::f64::consts::PI };
                    let draft = self.uniform(0.8, 1.6);
                    self.vessel(format!("{name}-boat-{k}"), "boat", Pose2::new(cx, cy, heading), len, beam, draft);
                }
                k += 1;
            }
            yf += slip;
        }
    }

    /// Isolated pilings and three-pile dolphins near `(x, y)`.
    fn clutter(&mut self, name: &str, x: f64, y: f64) {
        if self.rng.random::<f64>() < 0.5 {
            self.piling(name.to_string(), x, y);
        } else {
            for i in 0..3 {
                let a = i as f64 * std::f64::consts::TAU / 3.0;
                self.piling(format!("{name}-{i}"), x + 0.6 * a.cos(), y + 0.6 * a.sin());
            }
        }
    }

    fn finish(self, name: &str, description: String, georef: Georeference, extent: Extent, depth: f64) -> World {
        World {
            format: WORLD_FORMAT.into(),
            version: WORLD_VERSION,
            name: name.into(),
            description,
            based_on: None,
            georef,
            extent,
            seafloor: Seafloor::Flat { depth_m: depth },
            objects: self.objects,
        }
    }
}

/// A marina basin of `width` x `depth` metres: seawalls on three sides, a breakwater with a
/// mouth on the fourth, piers with finger docks from the shore, boats, clutter near the walls.
pub fn marina(name: &str, seed: u64, georef: Georeference, width: f64, basin: f64, piers: usize) -> World {
    let mut b = Builder::new(seed);
    let m = 15.0;
    b.land("shore-north", rect(-m, -m, width + m, 0.0));
    b.land("shore-west", rect(-m, 0.0, 0.0, basin + m));
    b.land("shore-east", rect(width, 0.0, width + m, basin + m));
    let mouth = b.uniform(25.0, 35.0);
    let bw = rect(mouth, basin, width, basin + 4.0);
    let toe = rect(mouth - 1.5, basin - 2.0, width, basin + 6.0);
    b.structure("breakwater".into(), "breakwater", 2.0, vec![bw], vec![toe], None);
    let max_len = basin * 0.45;
    for i in 0..piers {
        let x = width * (i as f64 + 1.0) / (piers as f64 + 1.0) + b.uniform(-4.0, 4.0);
        let len = b.uniform(0.65, 1.0) * max_len;
        b.pier_with_fingers(&format!("pier-{i}"), x, len);
    }
    let n = 3 + (b.rng.random::<u32>() % 4) as usize;
    for i in 0..n {
        // Along the side walls, clear of the fairway.
        let west = b.rng.random::<bool>();
        let x = if west { b.uniform(2.0, 5.0) } else { width - b.uniform(2.0, 5.0) };
        let y = b.uniform(max_len + 5.0, basin - 8.0);
        b.clutter(&format!("clutter-{i}"), x, y);
    }
    let ext = Extent { min: Point2::new(-m, -m), max: Point2::new(width + m, basin + m) };
    let desc = format!("Generated marina (seed {seed}): {piers} piers with finger docks, {width} x {basin} m basin");
    let depth = b.uniform(6.0, 9.0);
    b.finish(name, desc, georef, ext, depth)
}

/// A ship pier: a wide deck on a grid of pilings, a ship and a tug alongside, dolphins and a
/// quay wall with a breakwater across the mouth.
pub fn ship_pier(name: &str, seed: u64, georef: Georeference) -> World {
    let mut b = Builder::new(seed);
    let (width, basin, m) = (170.0, 120.0, 15.0);
    b.land("quay-north", rect(-m, -m, width + m, 0.0));
    b.land("shore-west", rect(-m, 0.0, 0.0, basin + m));
    b.land("shore-east", rect(width, 0.0, width + m, basin + m));
    let bw = rect(40.0, basin, width, basin + 5.0);
    let toe = rect(38.0, basin - 2.5, width, basin + 7.0);
    b.structure("breakwater".into(), "breakwater", 2.5, vec![bw], vec![toe], None);
    let (px, pw, pl) = (b.uniform(70.0, 90.0), b.uniform(12.0, 16.0), b.uniform(60.0, 75.0));
    let deck = rect(px - pw / 2.0, 0.0, px + pw / 2.0, pl);
    let mut piles = Vec::new();
    let mut y = 2.0;
    while y < pl - 0.5 {
        let mut x = px - pw / 2.0 + 0.6;
        while x < px + pw / 2.0 - 0.4 {
            piles.push(circle(x, y, 0.3));
            x += 4.5;
        }
        y += 5.0;
    }
    b.structure("ship-pier".into(), "pier", 3.0, vec![deck], piles, None);
    let (sl, sbm) = (b.uniform(45.0, 60.0), b.uniform(9.0, 13.0));
    let ship_c = Point2::new(px + pw / 2.0 + 1.5 + sbm / 2.0, 4.0 + sl / 2.0);
    let draft = b.uniform(3.0, 4.5);
    b.vessel("ship".into(), "ship", Pose2::new(ship_c.x, ship_c.y, std::f64::consts::FRAC_PI_2), sl, sbm, draft);
    let tug_c = Point2::new(px - pw / 2.0 - 1.2 - 3.0, b.uniform(15.0, 40.0));
    let tug_len = b.uniform(18.0, 25.0);
    b.vessel("tug".into(), "boat", Pose2::new(tug_c.x, tug_c.y, -std::f64::consts::FRAC_PI_2), tug_len, 6.0, 2.5);
    for i in 0..4 {
        let x = px + (i as f64 - 1.5) * 22.0;
        let y = pl + b.uniform(12.0, 20.0);
        b.clutter(&format!("dolphin-{i}"), x, y);
    }
    for i in 0..3 {
        let (x, y) = (b.uniform(3.0, 25.0), b.uniform(10.0, basin - 10.0));
        b.clutter(&format!("clutter-{i}"), x, y);
    }
    let ext = Extent { min: Point2::new(-m, -m), max: Point2::new(width + m, basin + m) };
    let desc =
        format!("Generated ship pier (seed {seed}): a {pw:.0} x {pl:.0} m pier on pilings with a ship alongside");
    let depth = b.uniform(9.0, 12.0);
    b.finish(name, desc, georef, ext, depth)
}

/// A closed basin with a central mole and structure along every wall, sized so that a
/// 90 x 45 m rectangle (270 m) can be flown around the mole with the sonar seeing structure
/// all the way round.
pub fn loop_harbour(name: &str, seed: u64, georef: Georeference) -> World {
    let mut b = Builder::new(seed);
    let (width, basin, m) = (140.0, 100.0, 15.0);
    b.land("shore-north", rect(-m, -m, width + m, 0.0));
    b.land("shore-west", rect(-m, 0.0, 0.0, basin + m));
    b.land("shore-east", rect(width, 0.0, width + m, basin));
    b.land("shore-south", rect(-m, basin, width + m, basin + m));
    let mole = rect(48.0, 45.0, 92.0, 56.0);
    b.structure("mole".into(), "quay", 2.0, vec![mole.clone()], vec![mole], None);
    // Short piers from the walls bring structure within sonar range of every leg of the loop.
    b.pier_with_fingers("pier-north", 35.0, 14.0);
    b.pier_with_fingers("pier-north-2", 100.0, 12.0);
    for (i, (x, y)) in
        [(12.0, 50.0), (128.0, 48.0), (70.0, 88.0), (40.0, 90.0), (105.0, 90.0), (70.0, 38.0)].iter().enumerate()
    {
        let (x, y) = (*x + b.uniform(-2.0, 2.0), *y + b.uniform(-1.0, 1.0));
        b.clutter(&format!("clutter-{i}"), x, y);
    }
    for (i, x) in [30.0, 60.0, 90.0].iter().enumerate() {
        let l = b.uniform(8.0, 12.0);
        b.vessel(format!("moored-south-{i}"), "boat", Pose2::new(*x, basin - 2.5, 0.0), l, 3.2, 1.2);
    }
    let ext = Extent { min: Point2::new(-m, -m), max: Point2::new(width + m, basin + m) };
    let desc = format!("Generated loop harbour (seed {seed}): a {width} x {basin} m basin around a central mole");
    b.finish(name, desc, georef, ext, 7.0)
}

/// `base` on a later day than its overhead image: every boat moved in its slip or gone, new
/// boats in other slips, and the floating finger docks rebuilt as decks on pilings (the camera
/// sees the deck, the sonar only the pilings). The harder case of the registration ablation;
/// trajectories planned for `base` fly here too.
pub fn changed_since_image(base: &World, name: &str, seed: u64) -> World {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let structures: Vec<Shape> = base
        .objects
        .iter()
        .filter(|o| o.class == ObjectClass::Structure)
        .flat_map(|o| o.above_water.iter().chain(&o.underwater).cloned())
        .collect();
    let centre = |o: &WorldObject| {
        let (lo, hi) = o.above_water[0].bounds();
        (lo + hi).scale(0.5)
    };
    // New boats moor in the slips, never out in the fairway beyond the finger docks.
    let slips_end = base
        .objects
        .iter()
        .filter(|o| o.kind == "finger-dock")
        .map(|o| o.above_water[0].bounds().1.y)
        .fold(f64::NEG_INFINITY, f64::max);
    let mut objects = Vec::new();
    let mut hulls: Vec<Point2> = Vec::new();
    let mut moved = Vec::new();
    for o in &base.objects {
        match o.class {
            ObjectClass::Structure if o.kind == "finger-dock" => {
                let (lo, hi) = o.above_water[0].bounds();
                let along_x = hi.x - lo.x > hi.y - lo.y;
                let (len, mid) =
                    if along_x { (hi.x - lo.x, (lo.y + hi.y) / 2.0) } else { (hi.y - lo.y, (lo.x + hi.x) / 2.0) };
                let mut piles = Vec::new();
                let n = (len / 2.5).ceil() as usize;
                for k in 0..=n {
                    let t = k as f64 * len / n as f64;
                    for side in [-0.35, 0.35] {
                        piles.push(if along_x {
                            circle(lo.x + t, mid + side, 0.15)
                        } else {
                            circle(mid + side, lo.y + t, 0.15)
                        });
                    }
                }
                objects.push(WorldObject { underwater: piles, draft_m: None, kind: "finger-pier".into(), ..o.clone() });
            }
            ObjectClass::Vessel => {
                // The boat of the image day, gone from the mission.
                objects.push(WorldObject { in_mission: Some(false), ..o.clone() });
                let c = centre(o);
                let heading = |s: &Shape| match s {
                    Shape::Polygon(p) => {
                        let d = p.vertices[2] - c;
                        d.y.atan2(d.x)
                    }
                    Shape::Circle(_) => 0.0,
                };
                let h = heading(&o.underwater[0]);
                if rng.random::<f64>() < 0.7 {
                    let shift = Point2::new(1.0, 0.0).rotate(h).scale(rng.random_range(-2.5..2.5));
                    moved.push((o.clone(), shift, rng.random_range(-8f64..8.0).to_radians(), "moved"));
                }
                if rng.random::<f64>() < 0.5 {
                    let slip = rng.random_range(8.5..10.0) * if rng.random::<bool>() { 1.0 } else { -1.0 };
                    moved.push((o.clone(), Point2::new(0.0, slip), 0.0, "new"));
                }
                hulls.push(c);
            }
            _ => objects.push(o.clone()),
        }
    }
    for (o, shift, turn, why) in moved {
        let c = centre(&o);
        let place = |s: &Shape| match s {
            Shape::Polygon(p) => {
                Shape::Polygon(Polygon::new(p.vertices.iter().map(|v| c + shift + (*v - c).rotate(turn)).collect()))
            }
            Shape::Circle(k) => circle(k.center.x + shift.x, k.center.y + shift.y, k.radius),
        };
        let (above, under): (Vec<Shape>, Vec<Shape>) =
            (o.above_water.iter().map(place).collect(), o.underwater.iter().map(place).collect());
        let corners: Vec<Point2> = above.iter().flat_map(|s| s.to_polygon(8).vertices).collect();
        let clear = corners.iter().all(|p| structures.iter().all(|s| s.distance(*p) > 0.3) && base.extent.contains(*p));
        let new_centre = c + shift;
        let apart = why == "moved" || (new_centre.y < slips_end && hulls.iter().all(|h| h.distance(new_centre) > 4.0));
        if clear && apart {
            hulls.push(new_centre);
            objects.push(WorldObject {
                id: format!("{}-{why}", o.id),
                in_overhead_image: Some(false),
                in_mission: Some(true),
                above_water: above,
                underwater: under,
                ..o
            });
        }
    }
    World {
        name: name.into(),
        description: format!(
            "{} on a later day (seed {seed}): boats moved, gone and new, finger docks on pilings",
            base.name
        ),
        based_on: Some(base.name.clone()),
        objects,
        ..base.clone()
    }
}

/// A harbour of the given kind with default proportions (for training-data generation).
pub fn generate(kind: HarbourKind, name: &str, seed: u64, georef: Georeference) -> World {
    match kind {
        HarbourKind::Marina => {
            let mut r = ChaCha8Rng::seed_from_u64(seed ^ 0x9E37_79B9);
            let width = 120.0 + 60.0 * r.random::<f64>();
            let basin = 80.0 + 30.0 * r.random::<f64>();
            marina(name, seed, georef, width.round(), basin.round(), 2 + (r.random::<u32>() % 3) as usize)
        }
        HarbourKind::ShipPier => ship_pier(name, seed, georef),
    }
}
