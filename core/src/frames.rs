//! Session data in the compact layout the inner loops want (docs/design.md,
//! "Performance shape"): frame-major marker positions with a seen mask, or
//! tool poses.

use crate::geometry::{Rigid, Vec3};

/// Frames of raw marker positions: `positions[j * n_markers + i]` is marker `i`
/// of frame `j` in tracker coordinates (mm); `seen` has the same layout.
/// Marker order is the tool's marker order. A marker not seen has an
/// unspecified position (zero by convention) and `seen = false`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MarkerFrames {
    /// Number of marker columns.
    pub n_markers: usize,
    /// Time stamp of each frame, seconds.
    pub times: Vec<f64>,
    /// Positions, frame-major.
    pub positions: Vec<Vec3>,
    /// Whether each position was seen, frame-major.
    pub seen: Vec<bool>,
}

impl MarkerFrames {
    /// Empty frames for `n_markers` markers.
    pub fn new(n_markers: usize) -> Self {
        Self { n_markers, ..Self::default() }
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.times.len()
    }

    /// Whether there is no frame.
    pub fn is_empty(&self) -> bool {
        self.times.is_empty()
    }

    /// Appends one frame; `positions[i]` is `None` for a marker not seen.
    pub fn push(&mut self, t: f64, positions: impl IntoIterator<Item = Option<Vec3>>) {
        let before = self.positions.len();
        for p in positions {
            self.seen.push(p.is_some());
            self.positions.push(p.unwrap_or_else(Vec3::zeros));
        }
        assert_eq!(self.positions.len() - before, self.n_markers, "frame width must equal n_markers");
        self.times.push(t);
    }

    /// Positions and seen mask of frame `j`.
    #[inline]
    pub fn frame(&self, j: usize) -> (&[Vec3], &[bool]) {
        let r = j * self.n_markers..(j + 1) * self.n_markers;
        (&self.positions[r.clone()], &self.seen[r])
    }

    /// Number of markers seen in frame `j`.
    pub fn seen_count(&self, j: usize) -> usize {
        self.frame(j).1.iter().filter(|s| **s).count()
    }

    /// Fraction of all marker samples that were seen.
    pub fn seen_fraction(&self) -> f64 {
        if self.seen.is_empty() {
            return 0.0;
        }
        self.seen.iter().filter(|s| **s).count() as f64 / self.seen.len() as f64
    }
}

/// Frames of tool poses (tool-to-tracker transforms), for trackers that report
/// no raw markers.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PoseFrames {
    /// Time stamp of each frame, seconds.
    pub times: Vec<f64>,
    /// Pose of each frame.
    pub poses: Vec<Rigid>,
}
