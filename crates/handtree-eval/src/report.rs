//! An evaluation as a person reads it: a text table, a JSON file with every curve and number,
//! and the field's PNG figures, written to an output folder. Everything is rendered in memory
//! first and each file is written atomically, so a failure leaves no partial output behind.

use std::fmt::Write as _;
use std::io;
use std::path::{Path, PathBuf};

use handtree_core::write_atomic;

use crate::evaluation::{Evaluation, MethodScore};
use crate::plot::{PlotError, Series, per_joint_chart, success_chart};

/// Why a report could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A figure could not be drawn.
    #[error(transparent)]
    Plot(#[from] PlotError),
    /// A file or the folder could not be written.
    #[error("{}: cannot write: {error}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The underlying error (in the message, not chained).
        error: io::Error,
    },
}

/// Thresholds (mm) shown as columns of the text table.
const TABLE_THRESHOLDS: [f64; 3] = [20.0, 40.0, 80.0];

impl Evaluation {
    /// The methods, best (lowest mean error) first; ties keep the given order.
    pub fn ranked(&self) -> Vec<&MethodScore> {
        let mut m: Vec<&MethodScore> = self.methods.iter().collect();
        m.sort_by(|a, b| a.mean_error_mm.total_cmp(&b.mean_error_mm));
        m
    }

    /// A plain-text table: mean error and max-error success rates at 20, 40, 80 mm.
    pub fn table(&self) -> String {
        let frames = self.methods.first().map_or(0, |m| m.frames);
        let mut out = format!(
            "{} ({} joints, subset {}), {} frames, ground truth {}\n",
            self.dataset,
            self.joint_names.len(),
            self.joint_subset,
            frames,
            self.ground_truth.display()
        );
        let width = self.methods.iter().map(|m| m.name.len()).max().unwrap_or(6).max(6);
        let _ = write!(out, "{:<width$}  {:>9}", "method", "mean (mm)");
        for t in TABLE_THRESHOLDS {
            let _ = write!(out, "  {:>7}", format!("SR@{t}"));
        }
        out.push('\n');
        for m in self.ranked() {
            let _ = write!(out, "{:<width$}  {:>9.3}", m.name, m.mean_error_mm);
            for t in TABLE_THRESHOLDS {
                match m.success_max_at(&self.thresholds_mm, t) {
                    Some(s) => {
                        let _ = write!(out, "  {:>6.1}%", 100.0 * s);
                    }
                    None => {
                        let _ = write!(out, "  {:>7}", "-");
                    }
                }
            }
            out.push('\n');
        }
        out
    }

    /// Every number and curve as pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("an evaluation always serialises")
    }

    /// Renders the figures and writes `evaluation.json`, `table.txt`, `success_max.png`,
    /// `success_mean.png` and `per_joint.png` into `dir` (created if needed). Returns the paths.
    pub fn write_report(&self, dir: &Path) -> Result<Vec<PathBuf>, ReportError> {
        let ranked = self.ranked();
        let labels: Vec<String> =
            ranked.iter().map(|m| format!("{} ({:.2} mm)", m.name, m.mean_error_mm)).collect();
        let curves = |pick: fn(&MethodScore) -> &[f64]| -> Vec<Series<'_>> {
            ranked.iter().zip(&labels).map(|(m, l)| Series { label: l, values: pick(m) }).collect()
        };
        let title = format!("{} ({} joints)", self.dataset.to_uppercase(), self.joint_names.len());
        let success_max = success_chart(
            &format!("{title}: worst joint error"),
            "Maximum allowed distance to GT (mm)",
            &self.thresholds_mm,
            &curves(|m| &m.success_max),
        )?;
        let success_mean = success_chart(
            &format!("{title}: mean joint error"),
            "Mean allowed distance to GT (mm)",
            &self.thresholds_mm,
            &curves(|m| &m.success_mean),
        )?;
        let mut groups = self.joint_labels.clone();
        groups.push("Mean".into());
        let bars: Vec<Vec<f64>> = ranked
            .iter()
            .map(|m| m.per_joint_mean_mm.iter().copied().chain([m.mean_error_mm]).collect())
            .collect();
        let bar_series: Vec<Series<'_>> =
            labels.iter().zip(&bars).map(|(l, v)| Series { label: l, values: v }).collect();
        let per_joint = per_joint_chart(&format!("{title}: per-joint mean error"), &groups, &bar_series)?;

        std::fs::create_dir_all(dir).map_err(|error| ReportError::Io { path: dir.into(), error })?;
        let (json, table) = (self.to_json(), self.table());
        let contents: [(&str, &[u8]); 5] = [
            ("evaluation.json", json.as_bytes()),
            ("table.txt", table.as_bytes()),
            ("success_max.png", &success_max),
            ("success_mean.png", &success_mean),
            ("per_joint.png", &per_joint),
        ];
        let mut written = Vec::with_capacity(contents.len());
        for (name, bytes) in contents {
            let path = dir.join(name);
            write_atomic(&path, bytes).map_err(|error| ReportError::Io { path: path.clone(), error })?;
            written.push(path);
        }
        Ok(written)
    }
}
