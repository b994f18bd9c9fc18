//! Polygons, circles and ray casting against them.

use super::Point2;
use serde::{Deserialize, Serialize};

/// A closed simple polygon; the last vertex connects back to the first.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Polygon {
    pub vertices: Vec<Point2>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Circle {
    pub center: Point2,
    pub radius: f64,
}

/// A line segment from `a` to `b`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    pub a: Point2,
    pub b: Point2,
}

/// An outline in the plane, as written in world files: `{ polygon = [[x, y], ...] }` or
/// `{ circle = { center = [x, y], radius = r } }`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Shape {
    Polygon(Polygon),
    Circle(Circle),
}

impl Polygon {
    pub fn new(vertices: Vec<Point2>) -> Self {
        Self { vertices }
    }

    /// An axis-aligned rectangle rotated by `angle` about its centre.
    pub fn rectangle(center: Point2, length: f64, width: f64, angle: f64) -> Self {
        let (hl, hw) = (length / 2.0, width / 2.0);
        let corners = [(-hl, -hw), (hl, -hw), (hl, hw), (-hl, hw)];
        Self::new(corners.iter().map(|&(x, y)| Point2::new(x, y).rotate(angle) + center).collect())
    }

    /// The axis-aligned rectangle with corners `(x0, y0)` and `(x1, y1)`.
    pub fn from_corners(x0: f64, y0: f64, x1: f64, y1: f64) -> Self {
        Self::new(vec![Point2::new(x0, y0), Point2::new(x1, y0), Point2::new(x1, y1), Point2::new(x0, y1)])
    }

    /// Signed area (positive for counter-clockwise vertices in x-y axes).
    pub fn signed_area(&self) -> f64 {
        self.edges().map(|s| s.a.cross(s.b)).sum::<f64>() / 2.0
    }

    pub fn edges(&self) -> impl Iterator<Item = Segment> + '_ {
        let n = self.vertices.len();
        (0..n).map(move |i| Segment { a: self.vertices[i], b: self.vertices[(i + 1) % n] })
    }

    /// Even-odd point-in-polygon test.
    pub fn contains(&self, p: Point2) -> bool {
        let mut inside = false;
        for s in self.edges() {
            if (s.a.y > p.y) != (s.b.y > p.y) {
                let x = s.a.x + (p.y - s.a.y) / (s.b.y - s.a.y) * (s.b.x - s.a.x);
                if p.x < x {
                    inside = !inside;
                }
            }
        }
        inside
    }

    /// Whether two edges that do not share a vertex cross each other.
    pub fn is_self_intersecting(&self) -> bool {
        let edges: Vec<Segment> = self.edges().collect();
        let n = edges.len();
        for i in 0..n {
            for j in (i + 2)..n {
                if i == 0 && j == n - 1 {
                    continue;
                }
                if edges[i].crosses(&edges[j]) {
                    return true;
                }
            }
        }
        false
    }
}

impl Segment {
    /// Proper crossing test (touching at end points does not count).
    pub fn crosses(&self, o: &Segment) -> bool {
        let d1 = self.b - self.a;
        let d2 = o.b - o.a;
        let denom = d1.cross(d2);
        if denom.abs() < 1e-12 {
            return false;
        }
        let w = o.a - self.a;
        let t = w.cross(d2) / denom;
        let u = w.cross(d1) / denom;
        t > 1e-9 && t < 1.0 - 1e-9 && u > 1e-9 && u < 1.0 - 1e-9
    }

    /// Ray `origin + t * dir` (|dir| = 1) against this segment: `t` of the hit and the segment's
    /// unit normal facing the ray.
    pub fn intersect_ray(&self, origin: Point2, dir: Point2) -> Option<(f64, Point2)> {
        let e = self.b - self.a;
        let denom = dir.cross(e);
        if denom.abs() < 1e-12 {
            return None;
        }
        let w = self.a - origin;
        let t = w.cross(e) / denom;
        let u = w.cross(dir) / denom;
        if t <= 0.0 || !(0.0..=1.0).contains(&u) {
            return None;
        }
        let len = e.norm();
        let mut n = Point2::new(-e.y / len, e.x / len);
        if n.dot(dir) > 0.0 {
            n = n.scale(-1.0);
        }
        Some((t, n))
    }
}

/// Where a ray enters a solid outline and where it leaves it again.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayCrossing {
    /// Distance along the ray to the entry point, metres.
    pub t_in: f64,
    /// Distance along the ray to the exit point, metres.
    pub t_out: f64,
    /// Outward unit normal of the surface at the entry point.
    pub normal: Point2,
}

impl Shape {
    pub fn is_finite(&self) -> bool {
        match self {
            Shape::Polygon(p) => p.vertices.iter().all(|v| v.is_finite()),
            Shape::Circle(c) => c.center.is_finite() && c.radius.is_finite(),
        }
    }

    pub fn contains(&self, p: Point2) -> bool {
        match self {
            Shape::Polygon(poly) => poly.contains(p),
            Shape::Circle(c) => p.distance(c.center) <= c.radius,
        }
    }

    /// (min, max) corners of the axis-aligned bounding box.
    pub fn bounds(&self) -> (Point2, Point2) {
        match self {
            Shape::Polygon(p) => {
                let mut lo = Point2::new(f64::INFINITY, f64::INFINITY);
                let mut hi = Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
                for v in &p.vertices {
                    lo = Point2::new(lo.x.min(v.x), lo.y.min(v.y));
                    hi = Point2::new(hi.x.max(v.x), hi.y.max(v.y));
                }
                (lo, hi)
            }
            Shape::Circle(c) => (
                Point2::new(c.center.x - c.radius, c.center.y - c.radius),
                Point2::new(c.center.x + c.radius, c.center.y + c.radius),
            ),
        }
    }

    /// The outline as a polygon (circles become a regular `n`-gon).
    pub fn to_polygon(&self, n: usize) -> Polygon {
        match self {
            Shape::Polygon(p) => p.clone(),
            Shape::Circle(c) => Polygon::new(
                (0..n)
                    .map(|i| {
                        let a = i as f64 / n as f64 * std::f64::consts::TAU;
                        Point2::new(c.center.x + c.radius * a.cos(), c.center.y + c.radius * a.sin())
                    })
                    .collect(),
            ),
        }
    }

    /// A ray from outside the shape against it (|dir| = 1).
    pub fn intersect_ray(&self, origin: Point2, dir: Point2) -> Option<RayCrossing> {
        match self {
            Shape::Circle(c) => {
                let oc = origin - c.center;
                let b = oc.dot(dir);
                let disc = b * b - (oc.dot(oc) - c.radius * c.radius);
                if disc < 0.0 {
                    return None;
                }
                let sq = disc.sqrt();
                let (t_in, t_out) = (-b - sq, -b + sq);
                if t_in <= 0.0 {
                    return None;
                }
                let hit = origin + dir.scale(t_in);
                Some(RayCrossing { t_in, t_out, normal: (hit - c.center).scale(1.0 / c.radius) })
            }
            Shape::Polygon(p) => {
                let mut first: Option<(f64, Point2)> = None;
                let mut last = f64::NEG_INFINITY;
                for e in p.edges() {
                    if let Some((t, n)) = e.intersect_ray(origin, dir) {
                        if first.is_none_or(|(tf, _)| t < tf) {
                            first = Some((t, n));
                        }
                        last = last.max(t);
                    }
                }
                let (t_in, normal) = first?;
                if p.contains(origin) {
                    return None;
                }
                Some(RayCrossing { t_in, t_out: last.max(t_in), normal })
            }
        }
    }
}

impl Segment {
    /// Distance from `p` to the closest point of the segment.
    pub fn distance(&self, p: Point2) -> f64 {
        let e = self.b - self.a;
        let l2 = e.dot(e);
        let t = if l2 > 0.0 { ((p - self.a).dot(e) / l2).clamp(0.0, 1.0) } else { 0.0 };
        p.distance(self.a + e.scale(t))
    }
}

impl Shape {
    /// Distance from `p` to the outline (0 inside).
    pub fn distance(&self, p: Point2) -> f64 {
        if self.contains(p) {
            return 0.0;
        }
        match self {
            Shape::Circle(c) => p.distance(c.center) - c.radius,
            Shape::Polygon(poly) => poly.edges().map(|e| e.distance(p)).fold(f64::INFINITY, f64::min),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rectangle_contains_centre_and_ray_hits_near_face() {
        let r = Shape::Polygon(Polygon::rectangle(Point2::new(10.0, 0.0), 2.0, 4.0, 0.0));
        assert!(r.contains(Point2::new(10.0, 0.0)));
        let hit = r.intersect_ray(Point2::new(0.0, 0.0), Point2::new(1.0, 0.0)).unwrap();
        assert!((hit.t_in - 9.0).abs() < 1e-9);
        assert!((hit.t_out - 11.0).abs() < 1e-9);
        assert!((hit.normal.x + 1.0).abs() < 1e-9);
    }

    #[test]
    fn circle_ray() {
        let c = Shape::Circle(Circle { center: Point2::new(5.0, 0.0), radius: 1.0 });
        let hit = c.intersect_ray(Point2::new(0.0, 0.0), Point2::new(1.0, 0.0)).unwrap();
        assert!((hit.t_in - 4.0).abs() < 1e-12 && (hit.t_out - 6.0).abs() < 1e-12);
        assert!(c.intersect_ray(Point2::new(0.0, 2.0), Point2::new(1.0, 0.0)).is_none());
    }

    #[test]
    fn bow_tie_is_self_intersecting() {
        let p = Polygon::new(vec![
            Point2::new(0.0, 0.0),
            Point2::new(1.0, 1.0),
            Point2::new(1.0, 0.0),
            Point2::new(0.0, 1.0),
        ]);
        assert!(p.is_self_intersecting());
        assert!(!Polygon::rectangle(Point2::default(), 1.0, 1.0, 0.3).is_self_intersecting());
    }
}
