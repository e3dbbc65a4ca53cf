//! 3D joint errors and the field's success-rate curves (Taylor et al. 2012, as every
//! depth hand pose paper reports them). Pure functions of the per-joint errors.

use handtree_core::CameraIntrinsics;

use crate::result_file::PoseTable;

/// Euclidean 3D errors in mm, frame-major: frame f, joint j at `f * joints + j`.
#[derive(Debug, Clone, PartialEq)]
pub struct JointErrors {
    joints: usize,
    mm: Vec<f64>,
}

/// The default thresholds of the field's success-rate plots: 0, 1, ..., 80 mm.
pub fn default_thresholds() -> Vec<f64> {
    (0..=80).map(f64::from).collect()
}

/// Every uvd triple of `table` in camera mm.
pub fn to_xyz(table: &PoseTable, camera: &CameraIntrinsics) -> Vec<[f64; 3]> {
    table.uvd().iter().map(|&p| camera.uvd_to_xyz(p)).collect()
}

impl JointErrors {
    /// Errors from per-joint errors in mm, frame-major. Panics if the length is not a
    /// multiple of `joints` (a programming error).
    pub fn from_mm(joints: usize, mm: Vec<f64>) -> Self {
        assert!(joints > 0 && mm.len().is_multiple_of(joints), "errors must be frames x joints");
        Self { joints, mm }
    }

    /// The distance between corresponding joints of two equally long xyz lists (mm).
    /// Panics if the lengths differ (callers check frame counts first, with file names).
    pub fn between(joints: usize, gt_xyz: &[[f64; 3]], pred_xyz: &[[f64; 3]]) -> Self {
        assert_eq!(gt_xyz.len(), pred_xyz.len(), "ground truth and prediction differ in length");
        let mm = gt_xyz
            .iter()
            .zip(pred_xyz)
            .map(|(g, p)| {
                let (dx, dy, dz) = (g[0] - p[0], g[1] - p[1], g[2] - p[2]);
                (dx * dx + dy * dy + dz * dz).sqrt()
            })
            .collect();
        Self::from_mm(joints, mm)
    }

    /// Joints per frame.
    pub fn joints(&self) -> usize {
        self.joints
    }

    /// Number of frames.
    pub fn frames(&self) -> usize {
        self.mm.len() / self.joints
    }

    /// The errors of frame `f` (mm).
    pub fn frame(&self, f: usize) -> &[f64] {
        &self.mm[f * self.joints..(f + 1) * self.joints]
    }

    /// A copy restricted to the given joints (indices into this layout), in that order.
    pub fn select(&self, joints: &[usize]) -> Self {
        let mm = self.mm.chunks_exact(self.joints).flat_map(|row| joints.iter().map(|&j| row[j])).collect();
        Self::from_mm(joints.len(), mm)
    }

    /// The mean 3D error over all frames and joints (mm): the field's headline number.
    pub fn mean(&self) -> f64 {
        accurate_sum(self.mm.iter().copied()) / self.mm.len() as f64
    }

    /// The mean error of each joint over all frames (mm).
    pub fn per_joint_mean(&self) -> Vec<f64> {
        (0..self.joints).map(|j| accurate_sum(self.column(j)) / self.frames() as f64).collect()
    }

    /// Each frame's worst joint error (mm).
    pub fn frame_max(&self) -> Vec<f64> {
        self.mm.chunks_exact(self.joints).map(|r| r.iter().copied().fold(0.0, f64::max)).collect()
    }

    /// Each frame's mean joint error (mm).
    pub fn frame_mean(&self) -> Vec<f64> {
        self.mm.chunks_exact(self.joints).map(|r| r.iter().sum::<f64>() / self.joints as f64).collect()
    }

    /// The errors of joint `j` over all frames (mm).
    pub fn column(&self, j: usize) -> impl Iterator<Item = f64> + '_ {
        self.mm.iter().skip(j).step_by(self.joints).copied()
    }
}

/// The fraction of `errors` that are <= each threshold (same order as `thresholds`).
/// With per-frame maxima this is the max-error success rate; with per-frame means, the
/// mean-error success rate; with one joint's errors, that joint's success rate.
pub fn success_rate(errors: impl IntoIterator<Item = f64>, thresholds: &[f64]) -> Vec<f64> {
    let mut sorted: Vec<f64> = errors.into_iter().collect();
    sorted.sort_unstable_by(f64::total_cmp);
    let n = sorted.len().max(1) as f64;
    thresholds.iter().map(|&t| sorted.partition_point(|&e| e <= t) as f64 / n).collect()
}

/// Neumaier's compensated sum: the mean does not depend on frame order beyond 1 ulp or so.
fn accurate_sum(values: impl Iterator<Item = f64>) -> f64 {
    let (mut sum, mut comp) = (0.0f64, 0.0f64);
    for v in values {
        let t = sum + v;
        comp += if sum.abs() >= v.abs() { (sum - t) + v } else { (v - t) + sum };
        sum = t;
    }
    sum + comp
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn hand_computed_example() {
        // Two frames, two joints: errors 3-4-5 triangle and a unit offset.
        let gt = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [0.0, 0.0, 0.0]];
        let pr = [[3.0, 4.0, 0.0], [0.0, 0.0, 1.0], [1.0, 1.0, 1.0], [0.0, 2.0, 0.0]];
        let e = JointErrors::between(2, &gt, &pr);
        assert_eq!(e.frame(0), &[5.0, 1.0]);
        assert_eq!(e.frame(1), &[0.0, 2.0]);
        assert_eq!(e.mean(), 2.0);
        assert_eq!(e.per_joint_mean(), vec![2.5, 1.5]);
        assert_eq!(e.frame_max(), vec![5.0, 2.0]);
        assert_eq!(e.frame_mean(), vec![3.0, 1.0]);
        assert_eq!(success_rate(e.frame_max(), &[0.0, 2.0, 4.9, 5.0]), vec![0.0, 0.5, 0.5, 1.0]);
        assert_eq!(e.select(&[1]).per_joint_mean(), vec![1.5]);
    }

    fn errors_strategy() -> impl Strategy<Value = JointErrors> {
        (1usize..6, 1usize..60).prop_flat_map(|(joints, frames)| {
            proptest::collection::vec(0.0f64..200.0, joints * frames)
                .prop_map(move |mm| JointErrors::from_mm(joints, mm))
        })
    }

    proptest! {
        #[test]
        fn success_rate_is_monotone_and_reaches_one(e in errors_strategy()) {
            let curve = success_rate(e.frame_max(), &default_thresholds());
            prop_assert!(curve.windows(2).all(|w| w[0] <= w[1]));
            prop_assert!(curve.iter().all(|&c| (0.0..=1.0).contains(&c)));
            let worst = e.frame_max().into_iter().fold(0.0, f64::max);
            let above = [worst, worst + 1e-9, worst + 1.0, 1e6];
            prop_assert!(success_rate(e.frame_max(), &above).iter().all(|&c| c == 1.0));
            let mean_curve = success_rate(e.frame_mean(), &above);
            prop_assert!(mean_curve.iter().all(|&c| c == 1.0));
        }

        #[test]
        fn mean_is_invariant_to_frame_order(e in errors_strategy(), seed in any::<u64>()) {
            let mut order: Vec<usize> = (0..e.frames()).collect();
            // A seeded Fisher-Yates shuffle of the frames.
            let mut s = seed | 1;
            for i in (1..order.len()).rev() {
                s ^= s << 13; s ^= s >> 7; s ^= s << 17;
                order.swap(i, (s % (i as u64 + 1)) as usize);
            }
            let mm = order.iter().flat_map(|&f| e.frame(f).to_vec()).collect();
            let shuffled = JointErrors::from_mm(e.joints(), mm);
            prop_assert!((shuffled.mean() - e.mean()).abs() <= 1e-12 * e.mean().max(1.0));
            let (a, b) = (shuffled.per_joint_mean(), e.per_joint_mean());
            prop_assert!(a.iter().zip(&b).all(|(x, y)| (x - y).abs() <= 1e-12 * y.max(1.0)));
            prop_assert_eq!(
                success_rate(shuffled.frame_max(), &default_thresholds()),
                success_rate(e.frame_max(), &default_thresholds())
            );
        }
    }
}
