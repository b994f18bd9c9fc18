//! g2o (`VERTEX_SE2` / `EDGE_SE2`) and TORO (`VERTEX2` / `EDGE2`) 2-D pose-graph files.
//!
//! g2o stores an edge's information matrix as the upper triangle in (x, y, theta) order:
//! `i11 i12 i13 i22 i23 i33`; TORO as `ixx ixy iyy itt ixt iyt`. Both tangent orders equal
//! ours, so the matrices carry over unchanged. Vertex ids are mapped to dense keys in order of
//! appearance; export writes the original ids back.

use super::pose_graph::{Factor, Key, NoiseModel, PoseGraph, RobustKernel, Values};
use crate::geometry::{Mat3, Pose2};
use std::collections::HashMap;
use std::fmt::Write as _;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum G2oError {
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path}:{line}: {message}")]
    Parse { path: String, line: usize, message: String },
}

/// A pose graph as read from a file, with the file's vertex ids.
pub struct G2oGraph {
    pub graph: PoseGraph,
    pub initial: Values,
    /// `ids[key]` is the file's id of the pose with that key.
    pub ids: Vec<i64>,
}

pub fn read(path: &std::path::Path) -> Result<G2oGraph, G2oError> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| G2oError::Io { path: name.clone(), source })?;
    parse(&text, &name)
}

pub fn parse(text: &str, name: &str) -> Result<G2oGraph, G2oError> {
    let mut keys: HashMap<i64, Key> = HashMap::new();
    let mut ids = Vec::new();
    let mut initial = Values::default();
    let mut edges = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let err = |message: String| G2oError::Parse { path: name.into(), line: n + 1, message };
        let mut it = line.split_whitespace();
        let Some(tag) = it.next() else { continue };
        let nums: Vec<f64> = it
            .map(|t| t.parse::<f64>().map_err(|_| err(format!("{t:?} is not a number"))))
            .collect::<Result<_, _>>()?;
        let need = |k: usize| {
            if nums.len() < k { Err(err(format!("{tag} needs {k} numbers, found {}", nums.len()))) } else { Ok(()) }
        };
        match tag {
            "VERTEX_SE2" | "VERTEX2" => {
                need(4)?;
                let id = nums[0] as i64;
                if keys.contains_key(&id) {
                    return Err(err(format!("vertex {id} defined twice")));
                }
                let key = ids.len();
                keys.insert(id, key);
                ids.push(id);
                initial.insert(key, Pose2::new(nums[1], nums[2], nums[3]));
            }
            "EDGE_SE2" | "EDGE2" => {
                need(11)?;
                let i = &nums[5..11];
                let info = if tag == "EDGE_SE2" {
                    Mat3::new(i[0], i[1], i[2], i[1], i[3], i[4], i[2], i[4], i[5])
                } else {
                    Mat3::new(i[0], i[1], i[4], i[1], i[2], i[5], i[4], i[5], i[3])
                };
                let noise = NoiseModel::from_information(&info)
                    .ok_or_else(|| err("information matrix is not positive definite".into()))?;
                edges.push((n + 1, nums[0] as i64, nums[1] as i64, Pose2::new(nums[2], nums[3], nums[4]), noise));
            }
            t if t.starts_with('#') => {}
            // Other records (FIX, parameters, 3-D types) are not part of a 2-D pose graph.
            _ => {}
        }
    }
    let mut graph = PoseGraph::new();
    for (line, a, b, z, noise) in edges {
        let key = |id: i64| {
            keys.get(&id).copied().ok_or_else(|| G2oError::Parse {
                path: name.into(),
                line,
                message: format!("edge refers to unknown vertex {id}"),
            })
        };
        graph.add_between(key(a)?, key(b)?, z, noise, RobustKernel::None);
    }
    Ok(G2oGraph { graph, initial, ids })
}

/// Writes `values` and the between factors of `graph` as g2o text (priors are not part of
/// the format and are left out).
pub fn write(graph: &PoseGraph, values: &Values, ids: Option<&[i64]>) -> String {
    let id = |k: Key| ids.map_or(k as i64, |ids| ids[k]);
    let mut out = String::new();
    for (k, p) in values.poses.iter().enumerate() {
        let _ = writeln!(out, "VERTEX_SE2 {} {} {} {}", id(k), p.x, p.y, p.yaw);
    }
    for f in &graph.factors {
        if let Factor::Between(b) = f {
            let i = b.noise.information();
            let z = b.measured;
            let _ = writeln!(
                out,
                "EDGE_SE2 {} {} {} {} {} {} {} {} {} {} {}",
                id(b.key1),
                id(b.key2),
                z.x,
                z.y,
                z.yaw,
                i[(0, 0)],
                i[(0, 1)],
                i[(0, 2)],
                i[(1, 1)],
                i[(1, 2)],
                i[(2, 2)]
            );
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors_with_line_numbers() {
        let text = "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0.1\nEDGE_SE2 0 1 1 0 0.1 100 0 0 100 0 400\n";
        let g = parse(text, "t.g2o").unwrap();
        assert_eq!((g.initial.len(), g.graph.factors.len()), (2, 1));
        let again = parse(&write(&g.graph, &g.initial, Some(&g.ids)), "again").unwrap();
        assert_eq!(again.initial, g.initial);
        let e = parse("VERTEX_SE2 0 0 0 0\nEDGE_SE2 0 7 1 0 0 1 0 0 1 0 1\n", "bad.g2o").err().unwrap().to_string();
        assert!(e.contains("bad.g2o:2") && e.contains("unknown vertex 7"), "{e}");
        let e = parse("VERTEX_SE2 0 0 x 0\n", "bad.g2o").err().unwrap().to_string();
        assert!(e.contains("bad.g2o:1"), "{e}");
    }
}
