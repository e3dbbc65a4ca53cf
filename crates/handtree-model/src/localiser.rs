//! Test-time hand centres: one [`Localiser`] for every consumer (the training loop's held-out
//! set, `eval --model`, `predict`, the ablation), so that a score is made on the path a user
//! runs. `depth` is the nearest-blob estimate refined by the run's centre network (where the
//! network has a hand score, the candidate blob it scores highest, refined); `file` reads a
//! centres file; `ground-truth` is the labelled diagnostic.

use std::sync::Arc;

use handtree_core::{
    CameraIntrinsics, CentreParams, CentreScratch, DepthImage, JointLayout, NoHand, hand_candidates_with,
};
use handtree_data::{CentreSource, CentreStrategy, SampleError};
use rayon::prelude::*;

use crate::centre_net::CentreNet;

/// How a set of frames gets its centres.
#[derive(Debug, Clone)]
pub struct Localiser<'a> {
    strategy: CentreStrategy,
    net: Option<&'a CentreNet>,
    given: Option<Arc<Vec<Option<[f64; 3]>>>>,
    /// The labels' layout (read by `ground-truth` only).
    layout: JointLayout,
}

impl<'a> Localiser<'a> {
    /// From the depth alone: the estimate, refined by `net` where the run has one; where `net`
    /// scores hands, the estimate's candidate it scores highest, refined.
    pub fn depth(net: Option<&'a CentreNet>) -> Self {
        Self { strategy: CentreStrategy::Depth, net, given: None, layout: JointLayout::default() }
    }

    /// From a centres file (camera mm per frame, in frame order; `None`: no centre for it).
    pub fn file(centres: Vec<Option<[f64; 3]>>) -> Self {
        Self {
            strategy: CentreStrategy::File,
            net: None,
            given: Some(Arc::new(centres)),
            layout: JointLayout::default(),
        }
    }

    /// The palm centre of labels in `layout`: a diagnostic.
    pub fn ground_truth(layout: JointLayout) -> Self {
        Self { strategy: CentreStrategy::GroundTruth, net: None, given: None, layout }
    }

    /// The strategy.
    pub fn strategy(&self) -> CentreStrategy {
        self.strategy
    }

    /// Whether the depth path refines its estimates with a network.
    pub fn refines(&self) -> bool {
        self.net.is_some()
    }

    /// The centres (camera mm) of frames `first .. first + frames.len()`; each frame is its depth
    /// and its labels (read only by `ground-truth`). On failure, the position in
    /// `frames` of the first frame without a centre, and why.
    pub fn centres(
        &self,
        first: u64,
        frames: &[(&DepthImage, &[[f64; 3]])],
        camera: &CameraIntrinsics,
    ) -> Result<Vec<[f64; 3]>, (usize, SampleError)> {
        if let (CentreStrategy::Depth, Some(net)) = (self.strategy, self.net) {
            let chosen = Self::chosen(net, frames, camera)?;
            let pairs: Vec<(&DepthImage, [f64; 3])> =
                frames.iter().zip(chosen).map(|((d, _), c)| (*d, c)).collect();
            return Ok(net.refine(&pairs, camera));
        }
        let source = self.source();
        let layout = self.layout.hand();
        // Estimating is per frame and independent: in parallel.
        let coarse: Vec<_> = frames
            .par_iter()
            .enumerate()
            .map(|(k, (depth, joints))| {
                source.centre(first + k as u64, depth, camera, layout, joints).map_err(|e| (k, e))
            })
            .collect::<Result<_, _>>()?;
        Ok(coarse)
    }

    /// For each frame, the candidate `net`'s hand score chooses among the depth-only estimate's
    /// (camera mm; the estimate itself where `net` has no score, its one candidate), or among the
    /// scene's places where none is a hand and `net` searches ([`CentreNet::choose_searching`]); on failure,
    /// the position in `frames` of the first frame without a hand.
    fn chosen(
        net: &CentreNet,
        frames: &[(&DepthImage, &[[f64; 3]])],
        camera: &CameraIntrinsics,
    ) -> Result<Vec<[f64; 3]>, (usize, SampleError)> {
        let params = CentreParams::default();
        let most = net.config().candidates();
        let mut candidates: Vec<(&DepthImage, Vec<[f64; 3]>)> = frames
            .par_iter()
            .map_init(CentreScratch::default, |scratch, (depth, _)| {
                (*depth, hand_candidates_with(depth, camera, &params, scratch, most))
            })
            .collect();
        if let Some(k) = candidates.iter().position(|(_, c)| c.is_empty()) {
            return Err((k, SampleError::NoHand(NoHand { min_pixels: params.min_pixels })));
        }
        let chosen =
            net.choose_searching(&mut candidates, camera, &params, &mut CentreScratch::default(), false);
        Ok(chosen.into_iter().zip(&candidates).map(|(k, (_, c))| c[k]).collect())
    }

    /// The centres the data crate can compute, before any refinement.
    fn source(&self) -> CentreSource {
        match self.strategy {
            CentreStrategy::GroundTruth => CentreSource::GroundTruth,
            CentreStrategy::File => CentreSource::Given(self.given.clone().unwrap_or_default()),
            CentreStrategy::Depth => CentreSource::Estimated(CentreParams::default()),
        }
    }

    /// The image pixels of a `size` (width, height) frame that the crop `spec` of frame `index`
    /// will read, where its centre is known before the depth (ground-truth and file centres;
    /// `None` for the depth path, which reads the whole frame): what a reader must make
    /// ([`CentreSource::crop_pixels`]).
    pub fn crop_pixels(
        &self,
        index: u64,
        camera: &CameraIntrinsics,
        size: (usize, usize),
        joints: &[[f64; 3]],
        spec: handtree_core::CropSpec,
    ) -> Option<handtree_core::PixelBox> {
        self.source().crop_pixels(index, camera, size, self.layout.hand(), joints, spec)
    }

    /// The centre of one frame.
    pub fn centre(
        &self,
        index: u64,
        depth: &DepthImage,
        joints: &[[f64; 3]],
        camera: &CameraIntrinsics,
    ) -> Result<[f64; 3], SampleError> {
        self.centres(index, &[(depth, joints)], camera).map(|c| c[0]).map_err(|(_, e)| e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use handtree_core::{estimate_centre, palm_centre};
    use handtree_data::{LabelledFrames, SynthConfig, SynthFrames};

    /// On synthetic frames: `depth` without a network is the estimate, `ground-truth` the palm
    /// centre, `file` the given centres, and a missing line is the frame's error.
    #[test]
    fn each_strategy_gives_its_own_centre() {
        let frames = SynthFrames::test(SynthConfig::default(), 1);
        let cam = frames.camera();
        let mut r = frames.reader();
        let f = r.read(0).unwrap();
        let (depth, joints) = (f.depth.clone(), f.joints.to_vec());
        let depth_only = Localiser::depth(None);
        assert!(!depth_only.refines());
        let c = depth_only.centre(0, &depth, &joints, &cam).unwrap();
        assert_eq!(c, estimate_centre(&depth, &cam, &CentreParams::default()).unwrap());
        let gt = Localiser::ground_truth(JointLayout::Canonical21).centre(0, &depth, &joints, &cam).unwrap();
        assert_eq!(gt, palm_centre(&joints.clone().try_into().unwrap()));
        let file = Localiser::file(vec![Some([1.0, 2.0, 600.0]), None]);
        assert_eq!(file.centre(0, &depth, &joints, &cam).unwrap(), [1.0, 2.0, 600.0]);
        let pairs = [(&depth, &joints[..]), (&depth, &joints[..])];
        let (k, e) = file.centres(0, &pairs, &cam).unwrap_err();
        assert_eq!(k, 1);
        assert!(e.to_string().contains("line 2"), "{e}");
    }
}
