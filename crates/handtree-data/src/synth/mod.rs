//! Synthetic hands: a procedural depth renderer that makes every part of handtree trainable and
//! testable with no downloads. A sample is drawn from (seed, index) alone, so the sequence is
//! endless, deterministic, and can be generated in any order on any number of threads.
//!
//! Pipeline per sample: shape + pose ([`pose_sampler`]) -> joints and flesh in the hand frame
//! ([`hand_model`]), mirrored for a left hand -> viewpoint and placement -> the scene around the
//! hand ([`scene`]: arm, body, planes, objects, a second hand) -> exact z-buffer ([`render`]) ->
//! sensor effects.

pub mod depth_noise;
pub mod fit;
pub mod hand_model;
pub mod layouts;
pub mod pose_sampler;
pub mod protocol;
pub mod render;
pub mod scene;
pub mod sensor;
pub mod writer;

use std::path::PathBuf;

use handtree_core::{CameraIntrinsics, Dataset, DepthImage, JOINT_COUNT, JointLayout, Rng};
use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::DataError;
use crate::frames::{Frame, FrameSource};
use hand_model::{HandPose, HandShape};
use pose_sampler::{PoseMix, ShapeRange, ViewRange};
use render::{PixelBox, Primitive, Renderer, SensorEffects};
pub use scene::SceneConfig;
use scene::{HandInView, Surroundings};
pub use sensor::SensorModel;

/// Everything that defines the synthetic distribution.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SynthConfig {
    /// Image width (pixels).
    pub width: usize,
    /// Image height (pixels).
    pub height: usize,
    /// The camera, in the convention of the labels (NYU's: y up).
    pub camera: CameraIntrinsics,
    /// How poses are drawn.
    pub pose: PoseMix,
    /// Body proportions.
    pub shape: ShapeRange,
    /// Viewpoints.
    pub view: ViewRange,
    /// Range of the palm centre's depth (mm).
    pub distance_mm: [f64; 2],
    /// The palm centre projects into the central fraction of the image given here.
    pub image_fraction: f64,
    /// Sensor effects; [`SensorEffects::NONE`] gives the exact z-buffer. Used where
    /// `sensor_models` is empty.
    pub sensor: SensorEffects,
    /// Depth cameras as models ([`SensorModel`]): one is applied to every sample; with several,
    /// one drawn per sample (the camera stays `camera`). Empty: the `sensor` effects. (Left out
    /// of files when empty, as before the models.)
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub sensor_models: Vec<SensorModel>,
    /// The share of samples (0-1) seen through `sensor_models`; the others get the `sensor`
    /// effects, so that a stream can add the camera models to the effects earlier runs trained
    /// on. 1 (the default, left out of files): every sample, as before the setting.
    #[serde(skip_serializing_if = "is_one")]
    pub sensor_models_share: f64,
    /// How consecutive samples relate: independent draws, or one hand moving smoothly.
    /// (Left out of files when independent, so that older configurations read and compare
    /// unchanged.)
    #[serde(skip_serializing_if = "Motion::is_independent")]
    pub motion: Motion,
    /// What surrounds the hand (left out of files when the hand is alone, as before scenes).
    #[serde(skip_serializing_if = "SceneConfig::is_hand_only")]
    pub scene: SceneConfig,
    /// Which hands are drawn (left out of files for right hands only, as before).
    #[serde(skip_serializing_if = "Chirality::is_right")]
    pub chirality: Chirality,
    /// How the hand's primitives join (left out of files for the capsules, as before).
    #[serde(skip_serializing_if = "HandSurface::is_capsules")]
    pub surface: HandSurface,
}

/// The surface of the hand model where its primitives (finger capsules, palm, metacarpals,
/// thenar, wrist and arm) meet.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum HandSurface {
    /// The primitives' sharp union: creases where a finger meets the palm or two fingers'
    /// roots meet, as every run before this setting was trained on.
    #[default]
    Capsules,
    /// One smooth solid: wherever two of the hand's primitives meet, a fillet of `radius_mm`
    /// closes the crease (a polynomial smooth union of their distances, `render::smooth_min`),
    /// as skin does over the finger webs and the knuckles. The arm joins the hand's solid; the
    /// surroundings stay sharp.
    Blended {
        /// The fillet's radius (mm): two surfaces farther apart than this are left as they are.
        radius_mm: f64,
    },
}

impl HandSurface {
    /// The sharp union.
    pub fn is_capsules(&self) -> bool {
        *self == HandSurface::Capsules
    }

    /// The fillet radius the renderer takes (mm; 0 for the sharp union).
    pub fn radius_mm(&self) -> f64 {
        match *self {
            HandSurface::Capsules => 0.0,
            HandSurface::Blended { radius_mm } => radius_mm,
        }
    }

    /// A fillet between 0.5 and 30 mm (a finger is 16-23 mm across; a larger radius would
    /// swallow the gaps between fingers).
    pub fn validate(&self) -> Result<(), String> {
        let r = self.radius_mm();
        if let HandSurface::Blended { .. } = self
            && !(0.5..=30.0).contains(&r)
        {
            return Err(format!("surface.radius_mm must be within 0.5-30 mm, got {r}"));
        }
        Ok(())
    }
}

/// Which hands a stream draws. A left hand is the right hand model mirrored (x, towards the
/// thumb, negated in the hand frame): its labels keep their meaning, the thumb stays joint 1-4.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Chirality {
    /// Right hands only.
    #[default]
    Right,
    /// Left and right hands, even odds.
    Both,
}

impl Chirality {
    /// Whether only right hands are drawn.
    pub fn is_right(&self) -> bool {
        *self == Chirality::Right
    }
}

/// How consecutive samples of a stream relate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Motion {
    /// Every sample drawn on its own (the training and test streams).
    #[default]
    Independent,
    /// One hand (one shape) moving smoothly, as a depth camera would see it: a new pose, view
    /// and position (a key) every `keyframe_every` samples, and in between the joint angles
    /// and the palm's position follow a Catmull-Rom spline through the keys and the view turns
    /// by slerp (eased). A replay source that looks live, with ground truth.
    Sequence {
        /// Samples from one key to the next (45 = 1.5 s at 30 frames/s).
        keyframe_every: usize,
    },
}

fn is_one(share: &f64) -> bool {
    *share == 1.0
}

impl Default for SynthConfig {
    /// NYU's camera and image size, hands 550-900 mm away, Kinect-like sensor effects.
    fn default() -> Self {
        let (width, height) = Dataset::Synth.image_size();
        Self {
            width,
            height,
            camera: Dataset::Synth.camera(),
            pose: PoseMix::default(),
            shape: ShapeRange::default(),
            view: ViewRange::default(),
            distance_mm: [550.0, 900.0],
            image_fraction: 0.6,
            sensor: SensorEffects::default(),
            sensor_models: Vec::new(),
            sensor_models_share: 1.0,
            motion: Motion::Independent,
            scene: SceneConfig::HAND_ONLY,
            chirality: Chirality::Right,
            surface: HandSurface::Capsules,
        }
    }
}

impl SynthConfig {
    /// Scenes as a depth camera sees them: a right hand with its whole arm, a body, planes,
    /// objects and a second hand (a left one) around it ([`SceneConfig::REALISTIC`]), in the
    /// views of use ([`ViewRange::WIDE`]), with adult finger and palm thickness
    /// ([`ShapeRange::ADULT`]), the Kinect-like sensor and NYU's camera. Right hands, as every
    /// dataset labels them: trained on both chiralities (`Chirality::Both`), the network
    /// predicted real right hands as left ones, the thumb where the little finger is (docs/real.md);
    /// a left hand is predicted as the mirror image of a right one (`handtree_core::hand`).
    pub fn realistic() -> Self {
        Self {
            scene: SceneConfig::REALISTIC,
            chirality: Chirality::Right,
            view: ViewRange::WIDE,
            shape: ShapeRange::ADULT,
            ..Self::default()
        }
    }

    /// This distribution seen by one sensor model, with its camera (intrinsics and image size).
    pub fn with_sensor(self, model: SensorModel) -> Self {
        let (camera, width, height) = model.camera();
        Self { camera, width, height, sensor_models: vec![model], ..self }
    }

    /// Checks the settings a user can get wrong (the scene's and the views' ranges, the
    /// distances), naming the setting.
    pub fn validate(&self) -> Result<(), String> {
        self.scene.validate()?;
        self.view.validate()?;
        self.shape.wrist_deg.validate()?;
        self.surface.validate()?;
        let share = self.sensor_models_share;
        if !(0.0..=1.0).contains(&share) {
            return Err(format!("sensor_models_share must be a share in [0, 1], got {share}"));
        }
        if share < 1.0 && self.sensor_models.is_empty() {
            return Err(format!("sensor_models_share = {share} needs sensor_models to share with"));
        }
        let [lo, hi] = self.distance_mm;
        if !(lo.is_finite() && hi.is_finite() && lo >= 100.0 && lo <= hi) {
            return Err(format!(
                "distance_mm must be [low, high] with 100 <= low <= high, got {:?}",
                self.distance_mm
            ));
        }
        Ok(())
    }
}

impl Motion {
    /// Whether samples are drawn on their own.
    pub fn is_independent(&self) -> bool {
        *self == Motion::Independent
    }
}

/// Where and how a hand is: its shape, pose, view (camera from hand frame) and the camera mm
/// point its palm centre is placed at.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Placement {
    shape: HandShape,
    pose: HandPose,
    rotation: Matrix3<f64>,
    target: Vector3<f64>,
    /// A left hand: the hand model mirrored before `rotation`.
    left: bool,
    /// The view looks from behind the hand.
    egocentric: bool,
}

impl Placement {
    /// Camera from hand frame, the mirror of a left hand included (orthogonal, det -1 then).
    fn transform(&self) -> Matrix3<f64> {
        self.rotation * hand_model::mirror(self.left)
    }

    /// The wrist (the hand frame's origin) in the camera frame (mm). The palm centre lies on
    /// the mirror plane (x = 0), so a left hand sits where a right one would.
    fn wrist(&self) -> Vector3<f64> {
        self.target - self.rotation * hand_model::palm_centre(&self.shape)
    }
}

/// Seed salts of a sequence's streams: its shape, and its sensor noise per sample.
const SEQUENCE_SHAPE: u64 = 0x5E9_0000_0000_5A9E;
const SEQUENCE_SENSOR: u64 = 0x5E9_0000_0000_5E45;
/// Seed salt of the scene around the hand (its own stream, so that a hand-only stream draws
/// exactly what it drew before scenes existed).
const SCENE: u64 = 0x5CE_0000_0000_0E0E;
/// The stream index of a sample's choice between `sensor_models` and the `sensor` effects.
const SENSOR_SHARE: u64 = 0x5E5_0000_0000_5A4E;

/// The Catmull-Rom spline through p0..p3 at t in [0, 1] between p1 and p2.
fn catmull_rom(p: [f64; 4], t: f64) -> f64 {
    let (t2, t3) = (t * t, t * t * t);
    0.5 * (2.0 * p[1]
        + (p[2] - p[0]) * t
        + (2.0 * p[0] - 5.0 * p[1] + 4.0 * p[2] - p[3]) * t2
        + (3.0 * p[1] - p[0] - 3.0 * p[2] + p[3]) * t3)
}

/// One synthetic hand's ground truth (its depth image stays in the [`Synthesizer`]).
#[derive(Debug, Clone, PartialEq)]
pub struct SynthSample {
    /// The 21 canonical joints in camera mm, in the convention of `SynthConfig::camera`.
    pub joints: [[f64; 3]; JOINT_COUNT],
    /// The joints in uvd (pixels, pixels, mm).
    pub uvd: [[f64; 3]; JOINT_COUNT],
    /// Whether each joint is seen: the surface at its pixel is its own flesh (within its radius
    /// plus 3 mm), not a nearer part of the hand. Measured before sensor effects.
    pub visible: [bool; JOINT_COUNT],
    /// The pose drawn.
    pub pose: HandPose,
    /// The shape drawn.
    pub shape: HandShape,
}

/// Smallest z component (camera frame, z forward) of the forearm's direction: a forearm may
/// point somewhat towards the camera, never straight at it.
const MAX_FOREARM_TOWARDS_CAMERA: f64 = -0.25;

/// The seed offset of the fixed test split: its frames never coincide with training frames.
pub const TEST_STREAM_SALT: u64 = 0x7E57_5E7D_0000_0001;

/// Draws and renders synthetic hands; owns its renderer, so keep one per thread.
pub struct Synthesizer {
    config: SynthConfig,
    renderer: Renderer,
    flesh: Vec<Primitive>,
    placed: Vec<Primitive>,
    surroundings: Surroundings,
}

impl Synthesizer {
    /// A synthesizer for `config`.
    pub fn new(config: SynthConfig) -> Self {
        let renderer = Renderer::new(config.camera, config.width, config.height);
        Self {
            config,
            renderer,
            flesh: Vec::new(),
            placed: Vec::new(),
            surroundings: Surroundings::default(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &SynthConfig {
        &self.config
    }

    /// The depth image of the last sample (mm, 0 = no reading).
    pub fn depth(&self) -> &DepthImage {
        self.renderer.image()
    }

    /// Draws and renders sample `index` of stream `seed` (under the configured [`Motion`]);
    /// its depth is then in [`Self::depth`].
    pub fn generate(&mut self, seed: u64, index: u64) -> SynthSample {
        self.generate_within(seed, index, &mut |_| None)
    }

    /// Draws sample `index` of stream `seed` as [`Self::generate`] does, and renders only the
    /// pixels that `needed` asks for, given the sample's joints (`None`: the whole frame). Each
    /// pixel asked for has exactly the depth of the whole frame's render, sensor effects that
    /// read neighbours included (the window is widened by [`SensorModel::REACH_PX`], and to the
    /// row's start where the sensor casts shadows); only the noise is drawn differently. The
    /// rest of the frame has no reading, and [`SynthSample::visible`] is false there.
    pub fn generate_within(
        &mut self,
        seed: u64,
        index: u64,
        needed: &mut dyn FnMut(&SynthSample) -> Option<PixelBox>,
    ) -> SynthSample {
        match self.config.motion {
            Motion::Independent => {
                let mut rng = Rng::stream(seed, index);
                let placement = self.draw(&mut rng, None);
                self.draw_surroundings(&placement, &mut Rng::stream(seed ^ SCENE, index));
                self.render_placement(&placement, &mut rng, needed)
            }
            Motion::Sequence { keyframe_every } => {
                let k = keyframe_every.max(1) as u64;
                let (key, t) = (index / k, (index % k) as f64 / k as f64);
                let shape = pose_sampler::sample_shape(
                    &mut Rng::stream(seed ^ SEQUENCE_SHAPE, 0),
                    &self.config.shape,
                );
                let keys = [key.saturating_sub(1), key, key + 1, key + 2]
                    .map(|j| self.draw(&mut Rng::stream(seed, j), Some(shape)));
                let mut pose = keys[1].pose;
                for (d, a) in pose.angles.iter_mut().enumerate() {
                    *a = catmull_rom(keys.map(|p| p.pose.angles[d]), t);
                }
                let mut target = keys[1].target;
                for d in 0..3 {
                    target[d] = catmull_rom(keys.map(|p| p.target[d]), t);
                }
                let quaternion = |m: &Matrix3<f64>| {
                    UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(*m))
                };
                let eased = t * t * (3.0 - 2.0 * t);
                let rotation = quaternion(&keys[1].rotation)
                    .slerp(&quaternion(&keys[2].rotation), eased)
                    .to_rotation_matrix()
                    .into_inner();
                // One hand (its chirality the first key's) and one scene for the whole
                // sequence, placed around the first key; the arm follows the hand to the
                // body's fixed shoulder.
                let anchor = self.draw(&mut Rng::stream(seed, 0), Some(shape));
                self.draw_surroundings(&anchor, &mut Rng::stream(seed ^ SCENE, 0));
                let placement = Placement {
                    shape,
                    pose: pose.clamped(),
                    rotation,
                    target,
                    left: anchor.left,
                    egocentric: keys[1].egocentric,
                };
                self.render_placement(&placement, &mut Rng::stream(seed ^ SEQUENCE_SENSOR, index), needed)
            }
        }
    }

    /// Draws a hand's shape (unless given), pose, view and placement from `rng`.
    fn draw(&self, rng: &mut Rng, shape: Option<HandShape>) -> Placement {
        let c = &self.config;
        let shape = shape.unwrap_or_else(|| pose_sampler::sample_shape(rng, &c.shape));
        let pose = pose_sampler::sample_pose(rng, &c.pose);
        // The body is behind the hand: views whose forearm points at the camera are redrawn.
        // A left hand with even odds where both are drawn (a sequence keeps its first key's).
        let left = c.chirality == Chirality::Both && rng.chance(0.5);
        let forearm = hand_model::mirror(left) * hand_model::forearm_direction(&shape);
        let mut view = pose_sampler::sample_view(rng, &c.view);
        for _ in 0..64 {
            if view.egocentric || (view.rotation * forearm).z >= MAX_FOREARM_TOWARDS_CAMERA {
                break;
            }
            view = pose_sampler::sample_view(rng, &c.view);
        }
        let (rotation, egocentric) = (view.rotation, view.egocentric);
        // Place the palm centre at a random depth and image position.
        let cam = *self.renderer.camera();
        let z = rng.uniform(c.distance_mm[0], c.distance_mm[1]);
        let half = c.image_fraction / 2.0;
        let u = c.width as f64 * rng.uniform(0.5 - half, 0.5 + half);
        let v = c.height as f64 * rng.uniform(0.5 - half, 0.5 + half);
        let target = Vector3::new((u - cam.cx) * z / cam.fx, (v - cam.cy) * z / cam.fy, z);
        Placement { shape, pose, rotation, target, left, egocentric }
    }

    /// Where the hand of `p` is, for its surroundings (camera mm).
    fn hand_in_view(&self, p: &Placement, joints_h: &[Vector3<f64>; JOINT_COUNT]) -> HandInView {
        let (r, wrist) = (p.transform(), p.wrist());
        HandInView {
            palm: p.target,
            wrist,
            forearm: r * hand_model::forearm_direction(&p.shape),
            scale: p.shape.palm,
            lowest_y: joints_h.iter().map(|j| (r * j + wrist).y).fold(f64::NEG_INFINITY, f64::max),
            left: p.left,
            egocentric: p.egocentric,
        }
    }

    /// Draws the scene around `p` into `self.surroundings` (nothing for a hand alone).
    fn draw_surroundings(&mut self, p: &Placement, rng: &mut Rng) {
        self.surroundings.clear();
        if self.config.scene.is_hand_only() {
            return;
        }
        let joints_h = hand_model::joints(&p.shape, &p.pose);
        let hand = self.hand_in_view(p, &joints_h);
        scene::surroundings(&self.config.scene, rng, &hand, &mut self.surroundings);
        // A second hand: its own shape, pose and view, the other chirality, with its arm.
        if let Some(at) = self.surroundings.second_hand_at {
            let mut other = self.draw(rng, None);
            other.target = at;
            other.left = !p.left;
            let joints = hand_model::joints(&other.shape, &other.pose);
            let arm = self.config.scene.arm;
            hand_model::flesh(&other.shape, &joints, !arm, &mut self.flesh);
            let (r, t) = (other.transform(), other.wrist());
            self.surroundings.primitives.extend(self.flesh.iter().map(|f| f.transformed(&r, &t)));
            if arm {
                let other_hand = self.hand_in_view(&other, &joints);
                scene::arm(&other_hand, None, &mut self.surroundings.primitives);
            }
        }
    }

    /// Renders `p` (sensor effects drawn from `rng`) inside the window `needed` asks for, and
    /// returns its ground truth.
    fn render_placement(
        &mut self,
        p: &Placement,
        rng: &mut Rng,
        needed: &mut dyn FnMut(&SynthSample) -> Option<PixelBox>,
    ) -> SynthSample {
        let joints_h = hand_model::joints(&p.shape, &p.pose);
        let (r, t) = (p.transform(), p.wrist());
        let mut sample = self.ground_truth(&p.shape, &p.pose, &r, &t, &joints_h);
        let whole = PixelBox::whole(self.config.width, self.config.height);
        let window = match needed(&sample) {
            None => whole,
            Some(b) => {
                let mut w = b.widened(SensorModel::REACH_PX, whole);
                if self.config.sensor_models.iter().any(|m| m.casts_shadows()) && !w.is_empty() {
                    w.u0 = 0;
                }
                w
            }
        };
        let arm = self.config.scene.arm;
        hand_model::flesh(&p.shape, &joints_h, !arm, &mut self.flesh);
        self.placed.clear();
        self.placed.extend(self.flesh.iter().map(|f| f.transformed(&r, &t)));
        let mut shift = Vector3::zeros();
        if arm {
            let hand = self.hand_in_view(p, &joints_h);
            shift = scene::body_shift(&self.config.scene, &hand, &self.surroundings);
            scene::arm(&hand, self.surroundings.shoulder.map(|s| s + shift), &mut self.placed);
        }
        let hand_and_arm = self.placed.len();
        self.surroundings.place_into(shift, &mut self.placed);
        self.renderer.render_within(&self.placed, hand_and_arm, self.config.surface.radius_mm(), window);
        self.mark_visible(&mut sample);
        match self.config.sensor_models.as_slice() {
            [] if self.config.sensor != SensorEffects::NONE => {
                let fx = self.config.sensor;
                self.renderer.apply_sensor(&fx, rng);
            }
            [] => {}
            // Drawn apart from `rng` (a generator seeded from its state), so that each sample is
            // the one the effects alone or the models alone would give.
            _ if self.config.sensor_models_share < 1.0
                && Rng::stream(rng.state()[0], SENSOR_SHARE).unit() >= self.config.sensor_models_share =>
            {
                let fx = self.config.sensor;
                self.renderer.apply_sensor(&fx, rng);
            }
            [model] => self.renderer.apply_model(*model, rng),
            models => {
                let model = models[rng.below(models.len())];
                self.renderer.apply_model(model, rng);
            }
        }
        sample
    }

    /// The sample's joints placed in the camera (its visibility still unmeasured).
    fn ground_truth(
        &self,
        shape: &HandShape,
        pose: &HandPose,
        rot: &Matrix3<f64>,
        t: &Vector3<f64>,
        joints_h: &[Vector3<f64>; JOINT_COUNT],
    ) -> SynthSample {
        let cam = self.renderer.camera();
        let mut out = SynthSample {
            joints: [[0.0; 3]; JOINT_COUNT],
            uvd: [[0.0; 3]; JOINT_COUNT],
            visible: [false; JOINT_COUNT],
            pose: *pose,
            shape: *shape,
        };
        for (j, p) in joints_h.iter().enumerate() {
            let q = rot * p + t;
            let uvd = cam.xyz_to_uvd([q.x, q.y, q.z]);
            out.uvd[j] = uvd;
            out.joints[j] = self.config.camera.uvd_to_xyz(uvd);
        }
        out
    }

    /// Measures which joints of `sample` the rendered frame shows (before sensor effects).
    fn mark_visible(&self, sample: &mut SynthSample) {
        let img = self.renderer.image();
        for (j, uvd) in sample.uvd.iter().enumerate() {
            let surface = img.get(uvd[0].round() as i64, uvd[1].round() as i64).unwrap_or(0.0) as f64;
            sample.visible[j] =
                surface > 0.0 && surface >= uvd[2] - hand_model::joint_radius(&sample.shape, j) - 3.0;
        }
    }
}

/// A synthetic dataset of `len` frames drawn on demand from (seed, index), as a [`FrameSource`]
/// (each load renders its frame; for throughput keep a [`Synthesizer`] per thread instead).
#[derive(Debug, Clone)]
pub struct SynthSet {
    /// The distribution.
    pub config: SynthConfig,
    /// The stream's seed.
    pub seed: u64,
    /// Number of frames.
    pub len: usize,
}

impl SynthSet {
    fn render(&self, i: usize) -> (DepthImage, SynthSample) {
        let mut s = Synthesizer::new(self.config.clone());
        let sample = s.generate(self.seed, i as u64);
        (s.depth().clone(), sample)
    }
}

impl FrameSource for SynthSet {
    fn len(&self) -> usize {
        self.len
    }
    fn camera(&self) -> CameraIntrinsics {
        self.config.camera
    }
    fn layout(&self) -> JointLayout {
        JointLayout::Canonical21
    }
    fn joints_into(&self, i: usize, out: &mut Vec<[f64; 3]>) {
        out.clear();
        out.extend_from_slice(&self.render(i).1.joints);
    }
    fn depth_path(&self, i: usize) -> PathBuf {
        PathBuf::from(format!("synth:{}/{i}", self.seed))
    }
    fn read_depth(&self, i: usize) -> Result<DepthImage, DataError> {
        Ok(self.render(i).0)
    }
    fn load(&self, i: usize) -> Result<Frame, DataError> {
        let (depth, sample) = self.render(i);
        Ok(Frame {
            path: self.depth_path(i),
            depth,
            camera: self.config.camera,
            joints: sample.joints.to_vec(),
            layout: JointLayout::Canonical21,
        })
    }
}
