//! Inference on depth frames, as a user runs it: each frame's hand centre from the run's
//! [`Localiser`] (depth-only and refined, or a centres file), the cube crop made where every
//! sample is made (`handtree_data::Sample`), the pose network, joints in camera mm. A left
//! hand ([`Hand::Left`]) is predicted as the right hand of the mirrored frame
//! (`handtree_core::hand`), its centre and joints mirrored back.

use std::path::Path;
use std::sync::Mutex;

use handtree_core::{
    CameraIntrinsics, CentreParams, CentreScratch, Crop, CropSpec, DepthImage, Hand, HandTracker, Located,
    Mirror, Offered,
};
use handtree_data::CentreStrategy;
use handtree_data::{Sample, SampleError};
use tch::Device;

use crate::centre_net::CentreNet;
use crate::error::TrainError;
use crate::localiser::Localiser;
use crate::model::{Engine, Model};
use crate::run_dir::RunDir;

/// One frame's prediction: its crop (with the transform back to camera mm) and its joints.
#[derive(Debug, Clone)]
pub struct Prediction {
    /// The crop around the centre, of the frame as given (for a left hand the network read
    /// the mirror image of this crop).
    pub crop: Crop,
    /// The joints in the run's layout (camera mm).
    pub joints: Vec<[f64; 3]>,
}

/// A trained model ready to predict.
pub struct Predictor {
    model: Model,
    hand: Hand,
    /// The mirrored frame of a left hand (one frame at a time: the live path).
    mirrored: Mutex<DepthImage>,
}

impl Predictor {
    /// Loads the run in `dir` (final weights, or the last checkpoint of an unfinished run),
    /// its pose network on `engine`.
    pub fn load(dir: &Path, device: Device, engine: Engine) -> Result<Self, TrainError> {
        let run = RunDir::new(dir);
        let mut model = Model::load(&run, device)?;
        model.use_engine(engine, &run)?;
        Ok(Self::from_model(model))
    }

    /// Wraps a model.
    pub fn from_model(model: Model) -> Self {
        Self { model, hand: Hand::Right, mirrored: Mutex::new(DepthImage::zeros(0, 0)) }
    }

    /// The same predictor for frames of `hand`.
    pub fn with_hand(self, hand: Hand) -> Self {
        Self { hand, ..self }
    }

    /// The same predictor with `passes` re-centred crops on the depth path, whatever its run's
    /// configuration says ([`ModelConfig::recentre`](crate::model_config::ModelConfig::recentre)).
    pub fn with_recentre(mut self, passes: usize) -> Self {
        self.model.config.model.recentre = passes;
        self
    }

    /// The same predictor with these test-time turns (degrees) of each re-centred crop,
    /// whatever its run's configuration says ([`ModelConfig::turns_deg`](crate::model_config::ModelConfig::turns_deg)); checked by the
    /// caller ([`crate::model_config::check_turns`]).
    pub fn with_turns(mut self, turns_deg: Vec<f64>) -> Self {
        self.model.config.model.turns_deg = turns_deg;
        self
    }

    /// The hand the frames show.
    pub fn hand(&self) -> Hand {
        self.hand
    }

    /// The model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The crop the network expects.
    pub fn crop_spec(&self) -> CropSpec {
        self.model.config.model.crop_spec()
    }

    /// Predicts frames `first ..` (`depths`, seen by `camera`) with centres from `localiser`.
    /// On failure, the position of the first frame without a centre and why; nothing is
    /// predicted then.
    pub fn predict_frames(
        &self,
        first: u64,
        depths: &[&DepthImage],
        camera: &CameraIntrinsics,
        localiser: &Localiser<'_>,
    ) -> Result<Vec<Prediction>, (usize, SampleError)> {
        match self.hand {
            Hand::Right => {
                let (_, crops, joints) = self.predict_seen(first, depths, camera, localiser, None)?;
                Ok(crops.into_iter().zip(joints).map(|(crop, joints)| Prediction { crop, joints }).collect())
            }
            Hand::Left => self.predict_mirrored(first, depths, camera, localiser),
        }
    }

    /// Centres, crops and joints of `depths` as `camera` sees them (camera mm); `mirror`: the
    /// frames are mirror images, and a centres file's centres (given in the frames as they
    /// were) are mirrored with them.
    #[allow(clippy::type_complexity)]
    fn predict_seen(
        &self,
        first: u64,
        depths: &[&DepthImage],
        camera: &CameraIntrinsics,
        localiser: &Localiser<'_>,
        mirror: Option<Mirror>,
    ) -> Result<(Vec<[f64; 3]>, Vec<Crop>, Vec<Vec<[f64; 3]>>), (usize, SampleError)> {
        let unlabelled: &[[f64; 3]] = &[];
        let pairs: Vec<(&DepthImage, &[[f64; 3]])> = depths.iter().map(|d| (*d, unlabelled)).collect();
        let mut centres = localiser.centres(first, &pairs, camera)?;
        if let (Some(m), CentreStrategy::File) = (mirror, localiser.strategy()) {
            centres.iter_mut().for_each(|c| *c = m.point(*c));
        }
        let mut crops = Vec::with_capacity(depths.len());
        for (k, (depth, c)) in depths.iter().zip(&centres).enumerate() {
            crops.push(self.crop_at(depth, camera, *c).map_err(|e| (k, e))?);
        }
        let refs: Vec<&Crop> = crops.iter().collect();
        let mut joints = self.model.predict_crops(&refs);
        if localiser.strategy() == CentreStrategy::Depth {
            let last = recentre(&self.model, depths, camera, &mut joints);
            for (crop, last) in crops.iter_mut().zip(last) {
                if let Some(last) = last {
                    *crop = last;
                }
            }
        }
        let centres = crops.iter().map(|c| c.transform().centre()).collect();
        Ok((centres, crops, joints))
    }

    /// [`Self::predict_frames`] for left hands: the right hands of the mirrored frames, their
    /// joints mirrored back, and the crops of the frames as given.
    fn predict_mirrored(
        &self,
        first: u64,
        depths: &[&DepthImage],
        camera: &CameraIntrinsics,
        localiser: &Localiser<'_>,
    ) -> Result<Vec<Prediction>, (usize, SampleError)> {
        let mut predictions = Vec::with_capacity(depths.len());
        // Frames of one width share a mirror (and a mirrored camera).
        let mut at = 0;
        while at < depths.len() {
            let width = depths[at].width();
            let end = at + depths[at..].iter().take_while(|d| d.width() == width).count();
            let mirror = Mirror::new(width);
            let mirrored: Vec<DepthImage> = depths[at..end]
                .iter()
                .map(|d| {
                    let mut out = DepthImage::zeros(0, 0);
                    mirror.depth_into(d, &mut out);
                    out
                })
                .collect();
            let refs: Vec<&DepthImage> = mirrored.iter().collect();
            let (centres, _, joints) = self
                .predict_seen(first + at as u64, &refs, &mirror.camera(camera), localiser, Some(mirror))
                .map_err(|(k, e)| (at + k, e))?;
            for (k, (joints, c)) in joints.into_iter().zip(&centres).enumerate() {
                let crop = self.crop_at(depths[at + k], camera, mirror.point(*c)).map_err(|e| (at + k, e))?;
                predictions
                    .push(Prediction { crop, joints: joints.into_iter().map(|j| mirror.point(j)).collect() });
            }
            at = end;
        }
        Ok(predictions)
    }

    /// The crop of `depth` at `centre` the network reads ([`crop_at`]).
    fn crop_at(
        &self,
        depth: &DepthImage,
        camera: &CameraIntrinsics,
        centre: [f64; 3],
    ) -> Result<Crop, SampleError> {
        crop_at(&self.model, depth, camera, centre)
    }

    /// The live path's hand finder: this run's centre network, copied so that it can locate
    /// the next frame's hand on a thread of its own while this predictor poses the last one;
    /// on ONNX Runtime with `threads` intra-op threads.
    pub fn centre_finder(&self, threads: usize) -> Result<CentreFinder, TrainError> {
        let net = self.model.centre.as_ref().map(|n| n.try_clone(threads)).transpose();
        let net = net.map_err(|e| TrainError::Run(format!("the centre network's copy: {e}")))?;
        Ok(CentreFinder {
            net,
            hand: self.hand,
            mirrored: DepthImage::zeros(0, 0),
            scratch: CentreScratch::default(),
        })
    }

    /// Runs both networks once on an empty `width` x `height` frame, so that the first real
    /// frame does not pay for the engines' first-run set-up (a live source would drop frames
    /// meanwhile).
    pub fn warm_up(&self, finder: &mut CentreFinder, camera: &CameraIntrinsics, width: usize, height: usize) {
        let depth = DepthImage::zeros(width, height);
        let centre = finder.refine(&depth, camera, [0.0, 0.0, 600.0]);
        let centre = if centre.iter().all(|c| c.is_finite()) && centre[2] > 100.0 {
            centre
        } else {
            [0.0, 0.0, 600.0]
        };
        let _ = self.predict_at(&depth, camera, centre);
    }

    /// Predicts one frame at a given depth-path centre (camera mm), re-centred as
    /// [`Self::predict_frames`] re-centres the depth path's: the live path, one frame at a time.
    pub fn predict_at(
        &self,
        depth: &DepthImage,
        camera: &CameraIntrinsics,
        centre: [f64; 3],
    ) -> Result<Prediction, SampleError> {
        if self.hand == Hand::Right {
            let (crop, joints) = self.posed_at(depth, camera, centre)?;
            return Ok(Prediction { crop, joints });
        }
        let (seen_centre, joints) = {
            let mut mirrored = self.mirrored.lock().unwrap_or_else(|p| p.into_inner());
            as_trained(self.hand, &mut mirrored, depth, camera, |depth, camera, map| {
                self.posed_at(depth, camera, map(centre))
                    .map(|(crop, joints)| (crop.transform().centre(), joints))
            })?
        };
        let mirror = Mirror::new(depth.width());
        let crop = self.crop_at(depth, camera, mirror.point(seen_centre))?;
        Ok(Prediction { crop, joints: joints.into_iter().map(|j| mirror.point(j)).collect() })
    }

    /// One frame's last crop and joints from a depth-path centre, in the frame as the network
    /// sees it ([`recentre`]).
    fn posed_at(
        &self,
        depth: &DepthImage,
        camera: &CameraIntrinsics,
        centre: [f64; 3],
    ) -> Result<(Crop, Vec<[f64; 3]>), SampleError> {
        let crop = self.crop_at(depth, camera, centre)?;
        let mut joints = self.model.predict_crops(&[&crop]);
        let last = recentre(&self.model, &[depth], camera, &mut joints).remove(0);
        Ok((last.unwrap_or(crop), joints.remove(0)))
    }
}

/// The hand centres of the live path (camera mm): the coarse depth-only centre refined by the
/// run's centre network, as on `predict`'s depth path, and the choice among a frame's
/// candidates. Made by [`Predictor::centre_finder`]; it owns its networks and buffers, so one
/// thread locates while another poses.
#[derive(Debug)]
pub struct CentreFinder {
    net: Option<CentreNet>,
    hand: Hand,
    /// The mirrored frame of a left hand.
    mirrored: DepthImage,
    /// The scene search's buffers.
    scratch: CentreScratch,
}

impl CentreFinder {
    /// Candidates a frame's hand is chosen among ([`crate::centre_net::CentreConfig::candidates`]):
    /// the blob rules' choice alone where the run's centre network has no hand score.
    pub fn candidates(&self) -> handtree_core::Candidates {
        self.net.as_ref().map_or(handtree_core::Candidates::RULES, |net| net.config().candidates())
    }

    /// `coarse` (camera mm, from the nearest blob or a tracker) refined by the run's centre
    /// network; unchanged where the run has none.
    pub fn refine(&mut self, depth: &DepthImage, camera: &CameraIntrinsics, coarse: [f64; 3]) -> [f64; 3] {
        let Some(net) = &self.net else { return coarse };
        as_trained(self.hand, &mut self.mirrored, depth, camera, |depth, camera, map| {
            map(net.refine(&[(depth, map(coarse))], camera)[0])
        })
    }

    /// One frame of the live path's localisation: `tracker` locates the hand, this finder's hand
    /// score choosing among candidates where the tracker asks (`observe` is shown each choice:
    /// the candidates, camera mm, and the index taken), then the centre network refines the
    /// located centre and the tracker keeps or refuses the refinement
    /// ([`HandTracker::follow`]).
    pub fn track(
        &mut self,
        tracker: &mut HandTracker,
        depth: &DepthImage,
        camera: &CameraIntrinsics,
        observe: &mut dyn FnMut(&[[f64; 3]], usize),
    ) -> Tracked {
        let params = tracker.params().centre;
        let located = tracker.locate_choosing(depth, camera, self.candidates(), &mut |c, offered| {
            let k = self.choose_offered(depth, camera, &params, c, offered);
            observe(c, k);
            k
        });
        let refined = located.centre().map(|c| self.refine(depth, camera, c));
        Tracked { located, refined, centre: refined.map(|r| tracker.follow(r)) }
    }

    /// Which of a frame's candidate centres (camera mm) the run's centre network scores as the
    /// hand, the scene's places (found with `params`' depth limits) appended to `candidates`
    /// where none is and the run searches ([`CentreNet::choose_searching`]); 0 where it has no
    /// score.
    pub fn choose(
        &mut self,
        depth: &DepthImage,
        camera: &CameraIntrinsics,
        params: &CentreParams,
        candidates: &mut Vec<[f64; 3]>,
    ) -> usize {
        self.choose_offered(depth, camera, params, candidates, Offered::Detecting)
    }

    /// [`Self::choose`], told what the tracker offers: a followed hand (the first candidate)
    /// that still scores as a hand is kept ([`CentreNet::choose_searching`]'s `keep_first`).
    fn choose_offered(
        &mut self,
        depth: &DepthImage,
        camera: &CameraIntrinsics,
        params: &CentreParams,
        candidates: &mut Vec<[f64; 3]>,
        offered: Offered,
    ) -> usize {
        let Some(net) = self.net.as_ref().filter(|n| n.scores()) else { return 0 };
        let keep_first = offered == Offered::Following;
        let scratch = &mut self.scratch;
        candidates.truncate(net.config().candidates().total());
        as_trained(self.hand, &mut self.mirrored, depth, camera, |depth, camera, map| {
            let seen: Vec<[f64; 3]> = candidates.iter().map(|&c| map(c)).collect();
            let mut frame = [(depth, seen)];
            let k = net.choose_searching(&mut frame, camera, params, scratch, keep_first)[0];
            // The places the search added, in this frame's camera.
            let [(_, seen)] = frame;
            let asked = candidates.len();
            candidates.extend(seen[asked..].iter().map(|&c| map(c)));
            k
        })
    }
}

/// A frame located by [`CentreFinder::track`] (camera mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tracked {
    /// Where the tracker found the hand, before the refinement.
    pub located: Located,
    /// The centre network's refinement of the located centre.
    pub refined: Option<[f64; 3]>,
    /// The hand's centre: the refinement, or the located centre where the tracker refused it.
    pub centre: Option<[f64; 3]>,
}

/// The cube crop of `depth` at `centre` (camera mm) that `model` reads: made where every
/// sample is made and turned as the run's crops are (`ModelConfig::roll`).
pub fn crop_at(
    model: &Model,
    depth: &DepthImage,
    camera: &CameraIntrinsics,
    centre: [f64; 3],
) -> Result<Crop, SampleError> {
    crop_turned(model, depth, camera, centre, 0.0)
}

/// [`crop_at`], turned `extra` radians further in its plane (crop pixels, from +u towards +v)
/// in the same resampling: a test-time view ([`ModelConfig::turns_deg`](crate::model_config::ModelConfig::turns_deg)).
pub fn crop_turned(
    model: &Model,
    depth: &DepthImage,
    camera: &CameraIntrinsics,
    centre: [f64; 3],
    extra: f64,
) -> Result<Crop, SampleError> {
    let mut views = crop_views(model, depth, camera, centre, &[extra])?;
    Ok(views.pop().expect("one view asked"))
}

/// The views of one crop: [`crop_turned`] at each of `extras` (radians), in that order, to the
/// bit. The crop is filled from the frame and its arm searched once; each view is one
/// resampling of that crop ([`upright::roll_by`](handtree_core::upright::roll_by)).
pub fn crop_views(
    model: &Model,
    depth: &DepthImage,
    camera: &CameraIntrinsics,
    centre: [f64; 3],
    extras: &[f64],
) -> Result<Vec<Crop>, SampleError> {
    let spec = model.config.model.crop_spec();
    let mut s = Sample::blank(spec);
    s.fill_at(depth, camera, &[], centre, spec)?;
    let arm = handtree_core::upright::arm_turn(&s.crop, model.config.model.roll);
    let mut views = Vec::with_capacity(extras.len());
    if let Some((&last, rest)) = extras.split_last() {
        for &extra in rest {
            let mut view = s.crop.clone();
            handtree_core::upright::roll_by(&mut view, arm, extra);
            views.push(view);
        }
        handtree_core::upright::roll_by(&mut s.crop, arm, last);
        views.push(s.crop);
    }
    Ok(views)
}

/// The depth path's last step ([`ModelConfig::recentre`](crate::model_config::ModelConfig::recentre) more crops of each frame): `joints`
/// come in as the joints (camera mm) of one crop of each of `depths` and leave as the mean of
/// every crop's, each further crop centred at the palm centre of the joints the frame's last
/// pass gave, and read as it is and at each of [`ModelConfig::turns_deg`](crate::model_config::ModelConfig::turns_deg)'s further turns (the
/// pass's joints the mean of its views). Returns each frame's last crop (unturned), `None`
/// where it was not cropped again (no re-centring, or a palm centre behind the camera: the
/// frame keeps what it has). Run wherever the depth path is scored: `predict`, `test`, `live`
/// and the run's report alike.
pub fn recentre(
    model: &Model,
    depths: &[&DepthImage],
    camera: &CameraIntrinsics,
    joints: &mut [Vec<[f64; 3]>],
) -> Vec<Option<Crop>> {
    let mut last_crops: Vec<Option<Crop>> = vec![None; depths.len()];
    let passes = model.config.model.recentre;
    if passes == 0 {
        return last_crops;
    }
    let hand = model.config.model.joints.hand();
    // Each view's further turn: none, then the run's turns.
    let extras: Vec<f64> =
        std::iter::once(0.0).chain(model.config.model.turns_deg.iter().map(|d| d.to_radians())).collect();
    let views = extras.len();
    let mut sums = joints.to_vec();
    let mut counts = vec![1.0; joints.len()];
    let mut last = joints.to_vec();
    for _ in 0..passes {
        // Each moved frame's views, in order: the crop, then its turns.
        let mut moved: Vec<usize> = Vec::with_capacity(depths.len());
        let mut crops: Vec<Crop> = Vec::with_capacity(depths.len() * views);
        for (k, depth) in depths.iter().enumerate() {
            let centre = hand.palm_centre(&last[k]);
            if let Ok(frame_views) = crop_views(model, depth, camera, centre, &extras) {
                last_crops[k] = Some(frame_views[0].clone());
                crops.extend(frame_views);
                moved.push(k);
            }
        }
        let refs: Vec<&Crop> = crops.iter().collect();
        let posed = model.predict_crops(&refs);
        for (&k, frame_poses) in moved.iter().zip(posed.chunks_exact(views)) {
            let mut pass = vec![[0.0; 3]; frame_poses[0].len()];
            for pose in frame_poses {
                for ((sum, p), j) in sums[k].iter_mut().zip(pass.iter_mut()).zip(pose) {
                    (0..3).for_each(|a| {
                        sum[a] += j[a];
                        p[a] += j[a] / views as f64;
                    });
                }
            }
            counts[k] += views as f64;
            last[k] = pass;
        }
    }
    for ((out, sum), n) in joints.iter_mut().zip(sums).zip(counts) {
        *out = sum.into_iter().map(|s| s.map(|v| v / n)).collect();
    }
    last_crops
}

/// `f` run on the frame as the run's networks (trained on right hands) see `hand`: `depth` and
/// `camera` themselves, or for a left hand the mirror image (drawn into `mirrored`) and its
/// camera; `f` is given the map of camera points (mm) between the two frames (the identity, or
/// the mirror, its own inverse).
fn as_trained<T>(
    hand: Hand,
    mirrored: &mut DepthImage,
    depth: &DepthImage,
    camera: &CameraIntrinsics,
    f: impl FnOnce(&DepthImage, &CameraIntrinsics, &dyn Fn([f64; 3]) -> [f64; 3]) -> T,
) -> T {
    match hand {
        Hand::Right => f(depth, camera, &|p| p),
        Hand::Left => {
            let mirror = Mirror::new(depth.width());
            mirror.depth_into(depth, mirrored);
            f(mirrored, &mirror.camera(camera), &|p| mirror.point(p))
        }
    }
}
