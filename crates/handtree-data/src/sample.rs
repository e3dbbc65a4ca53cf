//! Where a labelled frame becomes a sample: its hand centre is chosen the way the run says
//! ([`CentreSource`]), the cube crop is cut around it, and the labels (in the run's joint
//! layout) are kept in camera mm beside the crop and its transform. Every consumer (the training pipeline, the
//! held-out sets, `predict`, `eval --model`) makes its crops here.
//!
//! The test-time centre comes from the depth alone (the estimator of `hand_centre`, refined by
//! the run's learned centre network in the model crate) or from a centres file. Training crops
//! are centred on the ground-truth palm centre *plus* an offset drawn from the measured error of
//! that test-time estimator ([`CentreSource::Jittered`]), so the network learns to recover the
//! offset it will meet. [`CentreSource::GroundTruth`] exists only as a labelled diagnostic.

use std::fmt;
use std::str::FromStr;
use std::sync::Arc;

use handtree_core::{
    BadCentre, CameraIntrinsics, CentreParams, Crop, CropSpec, CropTransform, DepthImage, HandLayout, NoHand,
    PixelBox, Rng, estimate_centre,
};

/// How a run, or a command, finds the hand centre of a frame. One list: [`CentreStrategy::ALL`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CentreStrategy {
    /// From the frame alone: the nearest-blob estimate, refined by the run's centre network
    /// where it has one. What a user has; the default.
    Depth,
    /// A centres file in the field's format (REN's uvd, V2V-PoseNet's xyz), one line per frame.
    File,
    /// The palm centre of the labels. A diagnostic only: a user has no labels, and every output
    /// made this way is labelled so.
    GroundTruth,
}

impl CentreStrategy {
    /// Every strategy, in the order the CLI lists them.
    pub const ALL: [CentreStrategy; 3] =
        [CentreStrategy::Depth, CentreStrategy::File, CentreStrategy::GroundTruth];

    /// The name used on the command line and in files.
    pub fn name(self) -> &'static str {
        match self {
            CentreStrategy::Depth => "depth",
            CentreStrategy::File => "file",
            CentreStrategy::GroundTruth => "ground-truth",
        }
    }

    /// The label a score made with this strategy carries ("" for the user's own paths).
    pub fn diagnostic_label(self) -> &'static str {
        match self {
            CentreStrategy::GroundTruth => " [diagnostic: ground-truth centres]",
            _ => "",
        }
    }
}

impl fmt::Display for CentreStrategy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for CentreStrategy {
    type Err = handtree_core::UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        handtree_core::parse_named(s, &Self::ALL, Self::name, "centre strategy")
    }
}

/// The centre of each sample, as the data workers can compute it (no learned parts: the
/// refinement network runs in the model crate and hands its centres in as [`Self::Given`]).
#[derive(Debug, Clone, PartialEq)]
pub enum CentreSource {
    /// The palm centre of the labels (`HandLayout::palm_centre`; diagnostic).
    GroundTruth,
    /// The palm centre of the labels plus offset `residuals[k]` (camera mm), `k` drawn from
    /// (seed, sample index): the measured error distribution of the test-time estimator.
    Jittered {
        /// Measured (estimate - palm centre) offsets, mm.
        residuals: Arc<Vec<[f64; 3]>>,
        /// Seed of the draw.
        seed: u64,
    },
    /// The nearest-blob estimate from the depth alone, unrefined.
    Estimated(CentreParams),
    /// Centres given per sample index (a centres file, or centres refined by a network).
    Given(Arc<Vec<Option<[f64; 3]>>>),
}

/// Why a frame could not become a sample.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SampleError {
    /// The estimator found no hand.
    #[error("cannot estimate the hand centre: {0}")]
    NoHand(#[from] NoHand),
    /// The centres given have no centre for this frame.
    #[error("no hand centre given for frame {index} (1-based line {line})", line = index + 1)]
    NoCentre {
        /// 0-based frame index.
        index: u64,
    },
    /// The centre cannot define a crop.
    #[error(transparent)]
    BadCentre(#[from] BadCentre),
    /// A label-based centre was asked of a frame without labels in the layout.
    #[error("centring on the labels needs {wanted} joints ({layout}); the frame has {found}")]
    Unlabelled {
        /// The layout's name.
        layout: &'static str,
        /// Joints the layout has.
        wanted: usize,
        /// Joints the frame has.
        found: usize,
    },
}

impl CentreSource {
    /// The centre (camera mm) of sample `index`, a frame of `depth` seen by `camera` whose
    /// labels are `joints` in `layout` (camera mm; read only by the label-based sources).
    pub fn centre(
        &self,
        index: u64,
        depth: &DepthImage,
        camera: &CameraIntrinsics,
        layout: &HandLayout,
        joints: &[[f64; 3]],
    ) -> Result<[f64; 3], SampleError> {
        if let CentreSource::Estimated(p) = self {
            return Ok(estimate_centre(depth, camera, p)?);
        }
        self.centre_before_depth(index, layout, joints)
            .unwrap_or_else(|| unreachable!("only an estimate reads the depth"))
    }

    /// The centre of sample `index` where it is known before the frame's depth (every source
    /// but [`CentreSource::Estimated`], which returns `None`): from the labels `joints` in
    /// `layout`, or given.
    pub fn centre_before_depth(
        &self,
        index: u64,
        layout: &HandLayout,
        joints: &[[f64; 3]],
    ) -> Option<Result<[f64; 3], SampleError>> {
        let labelled = || {
            if joints.len() == layout.len() {
                Ok(())
            } else {
                Err(SampleError::Unlabelled {
                    layout: layout.layout.name(),
                    wanted: layout.len(),
                    found: joints.len(),
                })
            }
        };
        Some(match self {
            CentreSource::GroundTruth => labelled().map(|()| layout.palm_centre(joints)),
            CentreSource::Jittered { residuals, seed } => labelled().map(|()| {
                let c = layout.palm_centre(joints);
                if residuals.is_empty() {
                    return c;
                }
                let mut rng = Rng::stream(*seed ^ 0xCE47_0E5E, index);
                let r = residuals[(rng.next_u64() % residuals.len() as u64) as usize];
                [c[0] + r[0], c[1] + r[1], c[2] + r[2]]
            }),
            CentreSource::Estimated(_) => return None,
            CentreSource::Given(centres) => {
                centres.get(index as usize).copied().flatten().ok_or(SampleError::NoCentre { index })
            }
        })
    }

    /// The image pixels (of a `width x height` frame seen by `camera`) that the crop `spec` of
    /// sample `index` will read, where its centre is known before the depth: what a
    /// [`crate::FrameReader::read_part`] must make. `None`: the whole frame (an estimated
    /// centre, or one that cannot define a crop, whose error the sample then reports).
    #[allow(clippy::too_many_arguments)]
    pub fn crop_pixels(
        &self,
        index: u64,
        camera: &CameraIntrinsics,
        (width, height): (usize, usize),
        layout: &HandLayout,
        joints: &[[f64; 3]],
        spec: CropSpec,
    ) -> Option<PixelBox> {
        let centre = self.centre_before_depth(index, layout, joints)?.ok()?;
        Some(CropTransform::new(*camera, centre, spec).ok()?.image_box(width, height))
    }
}

/// A frame as the network sees it: the cube crop around the chosen centre (with its exact
/// transform back to camera mm) and the frame's labels (the run's joint layout) in camera mm.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// The crop; `crop.transform()` maps between camera mm and crop pixels.
    pub crop: Crop,
    /// The labels in the run's joint layout (camera mm); empty where the frame is unlabelled.
    pub joints: Vec<[f64; 3]>,
}

impl Sample {
    /// An empty sample of crop size `spec`, to be filled by [`Sample::fill_from_frame`] or [`Sample::fill_at`].
    pub fn blank(spec: CropSpec) -> Self {
        let t = CropTransform::new(CameraIntrinsics::NYU, [0.0, 0.0, 500.0], spec).expect("a valid centre");
        Self { crop: Crop::new(&DepthImage::zeros(1, 1), t), joints: Vec::new() }
    }

    /// Sample `index` of a frame, into this sample's buffers (no allocation once sized): the
    /// centre from `centre`, the crop `spec` around it; `joints` are the labels in `layout`.
    #[allow(clippy::too_many_arguments)]
    pub fn fill_from_frame(
        &mut self,
        index: u64,
        depth: &DepthImage,
        camera: &CameraIntrinsics,
        layout: &HandLayout,
        joints: &[[f64; 3]],
        centre: &CentreSource,
        spec: CropSpec,
    ) -> Result<(), SampleError> {
        let c = centre.centre(index, depth, camera, layout, joints)?;
        self.fill_at(depth, camera, joints, c, spec)
    }

    /// The crop `spec` of `depth` around `centre` (camera mm), with `joints` kept beside it.
    pub fn fill_at(
        &mut self,
        depth: &DepthImage,
        camera: &CameraIntrinsics,
        joints: &[[f64; 3]],
        centre: [f64; 3],
        spec: CropSpec,
    ) -> Result<(), SampleError> {
        self.crop.fill(depth, CropTransform::new(*camera, centre, spec)?);
        self.joints.clear();
        self.joints.extend_from_slice(joints);
        Ok(())
    }
}

/// Summary of centre errors (mm): how far estimated centres lie from the labels' palm centres.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CentreErrorStats {
    /// Frames measured.
    pub frames: usize,
    /// Median 3D distance (mm).
    pub median_mm: f64,
    /// 90th percentile of the 3D distance (mm).
    pub p90_mm: f64,
    /// Mean 3D distance (mm).
    pub mean_mm: f64,
}

impl CentreErrorStats {
    /// Statistics of the 3D lengths of `offsets` (mm); `None` if there are none.
    pub fn of(offsets: &[[f64; 3]]) -> Option<Self> {
        if offsets.is_empty() {
            return None;
        }
        let mut d: Vec<f64> =
            offsets.iter().map(|o| (o[0] * o[0] + o[1] * o[1] + o[2] * o[2]).sqrt()).collect();
        d.sort_by(f64::total_cmp);
        let q = |p: f64| d[((d.len() - 1) as f64 * p).round() as usize];
        Some(Self {
            frames: d.len(),
            median_mm: q(0.5),
            p90_mm: q(0.9),
            mean_mm: d.iter().sum::<f64>() / d.len() as f64,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use handtree_core::JointLayout;

    fn hand() -> Vec<[f64; 3]> {
        (0..21).map(|j| [j as f64, 2.0 * j as f64, 600.0 + j as f64]).collect()
    }

    fn canonical() -> &'static HandLayout {
        JointLayout::Canonical21.hand()
    }

    #[test]
    fn strategies_parse_from_their_names_only() {
        for s in CentreStrategy::ALL {
            assert_eq!(s.name().parse::<CentreStrategy>().unwrap(), s);
        }
        let e = "gt".parse::<CentreStrategy>().unwrap_err().to_string();
        assert!(e.contains("depth, file, ground-truth"), "{e}");
    }

    #[test]
    fn jitter_adds_a_measured_residual_deterministically() {
        let residuals = Arc::new(vec![[10.0, 0.0, 0.0], [0.0, -5.0, 3.0]]);
        let src = CentreSource::Jittered { residuals: residuals.clone(), seed: 4 };
        let img = DepthImage::zeros(8, 8);
        let j = hand();
        let c = canonical().palm_centre(&j);
        let mut seen = [false; 2];
        for i in 0..64 {
            let a = src.centre(i, &img, &CameraIntrinsics::NYU, canonical(), &j).unwrap();
            assert_eq!(a, src.centre(i, &img, &CameraIntrinsics::NYU, canonical(), &j).unwrap());
            let off = [a[0] - c[0], a[1] - c[1], a[2] - c[2]];
            let k = residuals.iter().position(|r| r == &off).expect("a residual");
            seen[k] = true;
        }
        assert_eq!(seen, [true, true], "both residuals are drawn");
    }

    #[test]
    fn given_centres_name_the_missing_line() {
        let src = CentreSource::Given(Arc::new(vec![Some([0.0, 0.0, 500.0]), None]));
        let img = DepthImage::zeros(8, 8);
        assert!(src.centre(0, &img, &CameraIntrinsics::NYU, canonical(), &hand()).is_ok());
        let e = src.centre(1, &img, &CameraIntrinsics::NYU, canonical(), &hand()).unwrap_err().to_string();
        assert!(e.contains("frame 1") && e.contains("line 2"), "{e}");
        assert!(src.centre(7, &img, &CameraIntrinsics::NYU, canonical(), &hand()).is_err());
    }

    #[test]
    fn error_stats_take_3d_lengths() {
        let s = CentreErrorStats::of(&[[3.0, 4.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 2.0]]).unwrap();
        assert_eq!((s.frames, s.median_mm, s.p90_mm), (3, 2.0, 5.0));
        assert!(CentreErrorStats::of(&[]).is_none());
    }
}
