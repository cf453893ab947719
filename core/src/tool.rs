//! Tools (rigid bodies): markers with positions and optional unit normals in
//! the tool frame, an optional tip and named targets (docs/method.md §1).

use crate::geometry::{Mat3, Vec3, centroid};
use std::collections::BTreeMap;

/// One marker (IRED) of a tool.
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    /// Identifier, unique within the tool.
    pub id: String,
    /// Position in the tool frame, mm.
    pub position: Vec3,
    /// Unit surface normal in the tool frame, when known.
    pub normal: Option<Vec3>,
}

/// A validated rigid body: at least three non-collinear markers with unique ids.
#[derive(Debug, Clone, PartialEq)]
pub struct Tool {
    /// Name of the tool.
    pub name: String,
    /// The active markers, in a fixed order that sessions follow.
    pub markers: Vec<Marker>,
    /// Pointer tip in the tool frame, mm.
    pub tip: Option<Vec3>,
    /// Named targets in the tool frame (lens, target, trocar…), mm.
    pub targets: BTreeMap<String, Vec3>,
}

/// Why a tool definition is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ToolError {
    /// Fewer than three markers.
    #[error("a tool needs at least 3 markers, got {0}")]
    TooFewMarkers(usize),
    /// Two markers share an id.
    #[error("marker id {0:?} appears more than once")]
    DuplicateId(String),
    /// The marker positions are coincident or collinear.
    #[error("marker positions are coincident or collinear")]
    Collinear,
    /// A coordinate is NaN or infinite.
    #[error("marker {0:?} has a non-finite coordinate")]
    NonFinite(String),
    /// A normal is further than the tolerance from unit length.
    #[error("normal of marker {id:?} has length {length}, not 1 within {tolerance}")]
    NotUnitNormal { id: String, length: f64, tolerance: f64 },
}

/// How far from unit length a normal may be and still be normalised.
pub const NORMAL_TOLERANCE: f64 = 1e-3;

impl Tool {
    /// Validates and builds a tool: ≥ 3 markers, unique ids, finite values,
    /// non-collinear positions, normals of unit length within
    /// [`NORMAL_TOLERANCE`] (renormalised exactly).
    pub fn new(
        name: impl Into<String>,
        mut markers: Vec<Marker>,
        tip: Option<Vec3>,
        targets: BTreeMap<String, Vec3>,
    ) -> Result<Self, ToolError> {
        if markers.len() < 3 {
            return Err(ToolError::TooFewMarkers(markers.len()));
        }
        let mut ids = std::collections::HashSet::new();
        for m in &mut markers {
            if !ids.insert(m.id.clone()) {
                return Err(ToolError::DuplicateId(m.id.clone()));
            }
            let finite = m.position.iter().chain(m.normal.iter().flat_map(|n| n.iter())).all(|v| v.is_finite());
            if !finite {
                return Err(ToolError::NonFinite(m.id.clone()));
            }
            if let Some(n) = &mut m.normal {
                let length = n.norm();
                if (length - 1.0).abs() > NORMAL_TOLERANCE {
                    return Err(ToolError::NotUnitNormal { id: m.id.clone(), length, tolerance: NORMAL_TOLERANCE });
                }
                *n /= length;
            }
        }
        let positions: Vec<Vec3> = markers.iter().map(|m| m.position).collect();
        if is_collinear(&positions) {
            return Err(ToolError::Collinear);
        }
        Ok(Self { name: name.into(), markers, tip, targets })
    }

    /// Marker positions in the tool frame, in marker order.
    pub fn positions(&self) -> Vec<Vec3> {
        self.markers.iter().map(|m| m.position).collect()
    }

    /// Whether every marker has a normal (needed for θ, φ and the systematic model).
    pub fn has_normals(&self) -> bool {
        self.markers.iter().all(|m| m.normal.is_some())
    }

    /// Index of the marker with this id.
    pub fn index_of(&self, id: &str) -> Option<usize> {
        self.markers.iter().position(|m| m.id == id)
    }
}

/// Whether points are coincident or collinear: the second eigenvalue of their
/// scatter matrix is below 1e-10 of the first (or all are zero).
pub fn is_collinear(points: &[Vec3]) -> bool {
    if points.len() < 3 {
        return true;
    }
    let c = centroid(points);
    let s: Mat3 = points.iter().map(|p| (p - c) * (p - c).transpose()).sum();
    let mut e: Vec<f64> = s.symmetric_eigenvalues().iter().copied().collect();
    e.sort_by(|a, b| b.total_cmp(a));
    e[0] <= 0.0 || e[1] <= 1e-10 * e[0]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(id: &str, x: f64, y: f64, n: Option<Vec3>) -> Marker {
        Marker { id: id.into(), position: Vec3::new(x, y, 0.0), normal: n }
    }

    #[test]
    fn validation() {
        let ok =
            vec![m("a", 0.0, 0.0, None), m("b", 1.0, 0.0, None), m("c", 0.0, 1.0, Some(Vec3::new(0.0, 0.0, 1.0005)))];
        let t = Tool::new("t", ok.clone(), None, BTreeMap::new()).unwrap();
        assert!((t.markers[2].normal.unwrap().norm() - 1.0).abs() < 1e-15);
        assert_eq!(Tool::new("t", ok[..2].to_vec(), None, BTreeMap::new()), Err(ToolError::TooFewMarkers(2)));
        let dup = vec![m("a", 0.0, 0.0, None), m("a", 1.0, 0.0, None), m("c", 0.0, 1.0, None)];
        assert_eq!(Tool::new("t", dup, None, BTreeMap::new()), Err(ToolError::DuplicateId("a".into())));
        let line = vec![m("a", 0.0, 0.0, None), m("b", 1.0, 0.0, None), m("c", 2.0, 0.0, None)];
        assert_eq!(Tool::new("t", line, None, BTreeMap::new()), Err(ToolError::Collinear));
        let bad_n =
            vec![m("a", 0.0, 0.0, Some(Vec3::new(0.0, 0.0, 1.1))), m("b", 1.0, 0.0, None), m("c", 0.0, 1.0, None)];
        assert!(matches!(Tool::new("t", bad_n, None, BTreeMap::new()), Err(ToolError::NotUnitNormal { .. })));
    }
}
