//! The one frame-order rule of every importer: frame times strictly
//! increase, and so do frame numbers where the format has them (module docs
//! of [`super`]). A 422 names the row (`row 7, column time`) or the JSON path
//! (`frames[3].t`).

use super::ImportError;

/// Where a frame came from, to name it in an error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum At {
    /// A CSV line (1-based, the header is row 1).
    Row(usize),
    /// Index `j` of a JSON document's `frames`.
    Json(usize),
}

impl At {
    fn field(self, column: &str) -> String {
        match self {
            At::Row(row) => format!("row {row}, column {column}"),
            At::Json(j) => format!("frames[{j}].{column}"),
        }
    }
}

/// Checks frames in upload order against the rule.
#[derive(Debug, Default)]
pub struct FrameOrder {
    last_number: Option<i64>,
    last_time: Option<f64>,
}

impl FrameOrder {
    /// A checker before the first frame.
    pub fn new() -> Self {
        Self::default()
    }

    /// Records the next frame: its number (`None` for formats without) and
    /// time `t`. A number or time not above the previous frame's → 422.
    pub fn next(&mut self, number: Option<i64>, t: f64, at: At) -> Result<(), ImportError> {
        if let (Some(n), Some(last)) = (number, self.last_number)
            && n <= last
        {
            return Err(ImportError::unusable(
                at.field("frame"),
                format!("frame number {n} after {last}: frame numbers must strictly increase (one frame once)"),
            ));
        }
        if let Some(last) = self.last_time
            && t <= last
        {
            let column = if matches!(at, At::Json(_)) { "t" } else { "time" };
            return Err(ImportError::unusable(
                at.field(column),
                format!("time {t} after {last}: frame times must strictly increase"),
            ));
        }
        self.last_number = number.or(self.last_number);
        self.last_time = Some(t);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strictly_increasing_numbers_and_times() {
        let mut o = FrameOrder::new();
        o.next(Some(1), 0.0, At::Row(2)).unwrap();
        o.next(Some(5), 0.1, At::Row(3)).unwrap();
        assert_eq!(o.next(Some(5), 0.2, At::Row(4)).unwrap_err().field, "row 4, column frame");
        assert_eq!(o.next(Some(4), 0.2, At::Row(4)).unwrap_err().field, "row 4, column frame");
        assert_eq!(o.next(Some(6), 0.1, At::Row(4)).unwrap_err().field, "row 4, column time");
        let mut o = FrameOrder::new();
        o.next(None, 0.5, At::Json(0)).unwrap();
        let e = o.next(None, 0.5, At::Json(1)).unwrap_err();
        assert_eq!(e.field, "frames[1].t");
        assert!(e.message.contains("strictly increase"), "{}", e.message);
        assert_eq!(o.next(None, 0.4, At::Json(1)).unwrap_err().field, "frames[1].t");
        o.next(None, 0.6, At::Json(1)).unwrap();
    }
}
