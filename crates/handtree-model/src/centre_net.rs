//! The learned centre refinement (as DeepPrior++ and V2V-PoseNet refine their hand centres): a
//! small CNN that reads a coarse cube crop around the depth-only estimate
//! (`handtree_core::estimate_centre`) and regresses the offset from that estimate to the palm
//! centre (the centroid of the four palm joints, the centre the pose network's training crops
//! are cut around). It is trained first by `handtree train` (stage 1, a few hundred steps on
//! frames of the run's own training data) and then frozen; its measured error on frames it did
//! not train on is what the pose network's training crops are jittered by.
//!
//! Two passes, as DeepPrior++ iterates its refinement: the coarse pass (a 400 mm cube around the
//! estimate) and a fine pass (a 200 mm cube around the coarse pass's output, applied twice, trained on palm
//! centres jittered by about the coarse pass's error); see [`FineConfig`].
//!
//! Shapes, per pass: input `[B, 1, S_c, S_c]` (depth relative to the pass's centre / half its
//! cube; cone background off the hand), output `[B, 3]` (offset / half its cube, camera axes).

use std::path::Path;
use std::time::Instant;

use crate::batch::network_input;
use crate::first_block::{FirstBlock, FirstBlockTape};
use crate::network::{channels_last, onnx_block, onnx_linear};
use crate::onnx::{Attribute, GraphBuilder, Mode};
use crate::onnx_engine::{EngineError, OrtSingle, calibrate_graph};
use crate::precision::ConvLayout;
use handtree_core::{
    CameraIntrinsics, Candidates, CentreParams, CentreScratch, Crop, CropSpec, CropTransform, DepthImage,
    Rng, scene_places_with,
};
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor, nn, nn::OptimizerConfig as _};

/// The centre network and its training (the run's `[centre]` table).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CentreConfig {
    /// Train and use the refinement; false: test-time centres are the depth-only estimate.
    pub refine: bool,
    /// Side of the coarse crop (pixels).
    pub input_size: usize,
    /// Edge of the coarse cube (mm): larger than the pose cube, so that the palm is inside it
    /// even when the estimate is pulled towards the forearm.
    pub cube_mm: f64,
    /// Output channels of the conv blocks (3x3 conv + ReLU + 2x2 max-pool each).
    pub channels: Vec<i64>,
    /// Width of the hidden FC layer.
    pub hidden: i64,
    /// Training steps (Adam) of each pass.
    pub steps: usize,
    /// Samples per step.
    pub batch: usize,
    /// Adam's learning rate.
    pub lr: f64,
    /// Training frames (the first ones of the run's training data).
    pub train_frames: usize,
    /// Frames after those on which the refined centre's error is measured; their offsets are
    /// the jitter of the pose network's training crops.
    pub calibration_frames: usize,
    /// Jitter the pose network's training crops by that measured error (the default); false
    /// centres them on the labels, a diagnostic (e.g. to test pure fitting capacity): such a
    /// network never sees the off-centre palms of test time.
    pub jitter: bool,
    /// Largest measured offset drawn as jitter (mm, its length); larger ones (the estimate on
    /// the wrong blob: no pose is read from such a crop) are left out. 0: every offset (what
    /// runs from before the setting did, and what a configuration without it reads as; the
    /// `cpu` and `paper` presets set 60 mm since 2026-12-23). Left out of files when 0.
    #[serde(skip_serializing_if = "is_zero")]
    pub jitter_max_mm: f64,
    /// A time budget for the whole stage (seconds, from its start: reading the frames, both
    /// passes' training, calibration): each pass measures its speed over its first steps and
    /// trains no more steps than fit its share of what is left (its lr drop at 3/4 of those).
    /// 0: `steps` whatever they take (the default; left out of files when 0). The demo gives
    /// the stage a quarter of its minutes, so that a slower host still leaves the pose
    /// network its share.
    #[serde(skip_serializing_if = "is_zero")]
    pub max_seconds: f64,
    /// Under the int8 inference engine, run the passes on their int8 graphs too
    /// ([`CentreNet::quantise`]); false (the default; left out of files when false): fp32 in
    /// ONNX Runtime. On the shipped model and a scene replay int8 made the live path 12 % faster
    /// and tracked 295 frames of 300 where fp32 tracks 296, 2994 of twelve sequences' 3600
    /// where fp32 tracks 3002 (docs/training.md, "The centre network in int8"), a trade left to
    /// the user.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub int8: bool,
    /// The fine pass; absent (run folders from before it): the coarse pass alone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fine: Option<FineConfig>,
    /// The coarse pass's hand score, which chooses among the depth-only estimate's candidate
    /// blobs; absent (run folders from before it): the blob rules' choice alone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score: Option<ScoreConfig>,
}

/// Whether a setting is at its zero, which files leave out.
fn is_zero<T: Default + PartialEq>(x: &T) -> bool {
    *x == T::default()
}

impl Default for CentreConfig {
    fn default() -> Self {
        Self {
            refine: true,
            input_size: 64,
            cube_mm: 400.0,
            channels: vec![16, 32, 64],
            hidden: 256,
            steps: 600,
            batch: 64,
            lr: 1e-3,
            train_frames: 4096,
            calibration_frames: 1024,
            jitter: true,
            jitter_max_mm: 0.0,
            max_seconds: 0.0,
            int8: false,
            fine: Some(FineConfig::default()),
            score: Some(ScoreConfig::default()),
        }
    }
}

impl CentreConfig {
    /// The coarse crop.
    pub fn crop_spec(&self) -> CropSpec {
        CropSpec { cube_mm: self.cube_mm, size: self.input_size }
    }

    /// Times the fine pass runs at test time (0 without one).
    pub fn fine_passes(&self) -> usize {
        self.fine.as_ref().map_or(0, |f| f.passes)
    }

    /// The fine pass's crop, where there is one (same pixels as the coarse crop).
    pub fn fine_spec(&self) -> Option<CropSpec> {
        self.fine.as_ref().map(|f| CropSpec { cube_mm: f.cube_mm, size: self.input_size })
    }

    /// Candidate centres per frame the network chooses among: the score's blob centres and
    /// places within them, or the blob rules' choice alone without a score.
    pub fn candidates(&self) -> Candidates {
        self.score.as_ref().map_or(Candidates::RULES, |s| Candidates { blobs: s.candidates, ends: s.ends })
    }

    /// The jitter offsets to draw from `measured` (all of them, or those within
    /// `jitter_max_mm`).
    pub fn jitter_offsets(&self, measured: &[[f64; 3]]) -> Vec<[f64; 3]> {
        let keep = |r: &&[f64; 3]| {
            self.jitter_max_mm <= 0.0 || r.iter().map(|x| x * x).sum::<f64>().sqrt() <= self.jitter_max_mm
        };
        measured.iter().filter(keep).copied().collect()
    }

    /// Checks the values.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.jitter_max_mm.is_finite() && self.jitter_max_mm >= 0.0) {
            return Err(format!(
                "centre.jitter_max_mm {} must be 0 (no cap) or positive",
                self.jitter_max_mm
            ));
        }
        if !(self.max_seconds.is_finite() && self.max_seconds >= 0.0) {
            return Err(format!("centre.max_seconds {} must be 0 (no budget) or positive", self.max_seconds));
        }
        if let Some(f) = &self.fine
            && !(f.cube_mm > 0.0
                && f.jitter_mm >= 0.0
                && f.jitter_mm.is_finite()
                && f.passes >= 1
                && f.crops_per_frame >= 1)
        {
            return Err(
                "centre.fine: cube_mm must be positive, jitter_mm finite and >= 0, passes and crops_per_frame >= 1"
                    .into(),
            );
        }
        if let Some(sc) = &self.score
            && !(sc.candidates >= 1
                && sc.hand_mm > 0.0
                && sc.not_hand_mm >= sc.hand_mm
                && sc.not_hand_mm.is_finite()
                && sc.weight > 0.0
                && sc.weight.is_finite())
        {
            return Err(
                "centre.score: candidates must be >= 1, 0 < hand_mm <= not_hand_mm (finite), weight positive and finite"
                    .into(),
            );
        }
        let pools = self.channels.len() as u32;
        if self.input_size < 8 || !self.input_size.is_multiple_of(2usize.pow(pools)) {
            return Err(format!(
                "centre.input_size {} must be at least 8 and divisible by 2^{pools} (one pool per block)",
                self.input_size
            ));
        }
        if self.channels.is_empty() || self.channels.iter().any(|&c| c <= 0) || self.hidden <= 0 {
            return Err("centre.channels and centre.hidden must be positive".into());
        }
        if !(self.cube_mm > 0.0 && self.lr > 0.0) || self.batch == 0 {
            return Err("centre.cube_mm, centre.lr and centre.batch must be positive".into());
        }
        if self.refine && (self.steps == 0 || self.train_frames == 0) {
            return Err("centre.steps and centre.train_frames must be positive when refine is on".into());
        }
        Ok(())
    }
}

/// The second, finer pass of the refinement (DeepPrior++ iterates its refinement): a network of
/// the coarse pass's shape on a smaller cube around the coarse pass's output. It trains on crops
/// centred on the palm centre plus a Gaussian offset, so that it has seen centres at the coarse
/// pass's error (measured: median ~9 mm) and nearer; the coarse pass, trained only on the
/// nearest-blob estimate's error (median ~34 mm), is biased when fed its own output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FineConfig {
    /// Edge of the fine cube (mm).
    pub cube_mm: f64,
    /// Standard deviation (mm, per camera axis) of the training crops' offset from the palm
    /// centre.
    pub jitter_mm: f64,
    /// Times the fine pass is applied at test time, each around the previous output.
    pub passes: usize,
    /// Training crops per training frame, each around its own offset draw.
    #[serde(default = "one")]
    pub crops_per_frame: usize,
}

fn one() -> usize {
    1
}

impl Default for FineConfig {
    fn default() -> Self {
        Self { cube_mm: 200.0, jitter_mm: 6.0, passes: 2, crops_per_frame: 3 }
    }
}

/// The coarse pass's hand score (a fourth output, a logit): whether the palm centre lies near the
/// crop's centre. In a scene the blob rules of `handtree_core::estimate_centre` often take a
/// forearm, a table's edge, a ball or the body for the hand (on the realistic scenes the rules'
/// choice is within 60 mm of the palm in 72 % of frames, and one of their first four candidate
/// blobs in 82 %); the score reads the crop around each candidate
/// (`handtree_core::hand_candidates_with`) and the highest one is refined. It trains on crops
/// around the candidates of the centre network's training frames, by logistic loss: hands
/// within `hand_mm` of the palm centre, not hands beyond `not_hand_mm`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScoreConfig {
    /// Blob centres per frame scored at test time and trained on (the rules' choice first).
    pub candidates: usize,
    /// Places within those blobs scored too, after their centres, to `candidates + ends` in all
    /// (`handtree_core::Candidates`: the ends of each blob's main axis, its nearest point),
    /// where a hand merged with its arm or the body into one blob. 0 (the presets' default, and
    /// what a table without the key reads; left out of files when 0): blob centres alone. 2 is
    /// the realistic scenes' setting (docs/real.md, "Places within the blobs": 4.7 mm better on
    /// their held-out set at 1000 steps); on today's hand-only hands it chose a wrong place on
    /// a real NYU frame (1740: 176.6 mm, 100.7 with the blob centres alone), so it is not a
    /// default. The shipped model sets 2: its hand score, trained on blob centres alone, keeps
    /// every real frame's choice with them and gains 6.1 mm on its own held-out scenes
    /// (docs/model.md, leg 5).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub ends: usize,
    /// Where none of a frame's candidates scores as the hand (a logit below 0), the places of
    /// the whole scene (`handtree_core::scene_places_with`, cells of this edge, mm, the nearest
    /// [`SEARCH_PLACES`]) are scored too, and the best of those scored as the hand is taken:
    /// the hand that the blob rules' places miss, as where an arm and a body merge into one
    /// blob. The live tracker then also asks the score of the hand it follows on every frame,
    /// and a followed arm or body that does not score as a hand gives way to the search's
    /// place. At test time only (the score trains on the blobs' candidates). 0 (the presets'
    /// default, the shipped model's, and what a table without the key reads; left out of files
    /// when 0): no search. 120 tracks 2.5 % more frames of twenty scene sequences (5128 against
    /// 5001 of 6000) but moved the real NYU frame with a body off its hand and costs live 10-15
    /// % of its frame rate (docs/real.md, "Searching the scene where no candidate is a hand"),
    /// so it is a setting.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub search_mm: f64,
    /// A candidate this near the palm centre (mm) is the hand: inside the coarse cube, from
    /// where the coarse pass's offset reaches the palm.
    pub hand_mm: f64,
    /// A candidate farther than this from the palm centre (mm) is not the hand; between the two
    /// the score is not trained.
    pub not_hand_mm: f64,
    /// Weight of the score's logistic loss beside the offset's squared error (half-cube units).
    pub weight: f64,
}

impl Default for ScoreConfig {
    fn default() -> Self {
        Self { candidates: 4, ends: 0, search_mm: 0.0, hand_mm: 100.0, not_hand_mm: 150.0, weight: 0.1 }
    }
}

/// Most places of the scene scored where a frame's candidates hold no hand
/// ([`ScoreConfig::search_mm`]): the nearest 48 cells, about a scene of a body and a table in
/// 120 mm cells (38 a frame on average in twelve realistic scene sequences).
pub const SEARCH_PLACES: usize = 48;

/// The index of the highest of `scores` (the first of equals; 0 where empty).
fn highest(scores: &[f64]) -> usize {
    (0..scores.len()).fold(0, |best, k| if scores[k] > scores[best] { k } else { best })
}

/// The refinement: the coarse pass, then the fine pass where configured.
#[derive(Debug)]
pub struct CentreNet {
    coarse: Pass,
    fine: Option<Pass>,
    config: CentreConfig,
    /// How the passes run in ONNX Runtime, where inference runs there.
    ort: Option<OnOrt>,
}

/// The ONNX Runtime setting of the passes, which a copy for another thread repeats: their int8
/// graphs where they run in int8 (else fp32 graphs of the weights).
#[derive(Debug, Clone)]
struct OnOrt {
    int8: Option<CentreInt8>,
}

/// The int8 graphs of the centre network's passes (static QDQ quantisation, as the pose
/// network's `model_int8.onnx`), written by [`CentreNet::quantise`]; a run keeps them as
/// `centre_int8.onnx` and `centre_fine_int8.onnx`.
#[derive(Debug, Clone)]
pub struct CentreInt8 {
    /// The coarse pass's graph.
    pub coarse: Vec<u8>,
    /// The fine pass's graph, for a network with one.
    pub fine: Option<Vec<u8>>,
}

/// One pass: a small CNN over a cube crop around a centre, regressing the offset to the palm
/// centre in units of half its cube, and, for a scored coarse pass, the hand score's logit.
#[derive(Debug)]
struct Pass {
    vs: nn::VarStore,
    convs: Vec<nn::Conv2D>,
    fc: nn::Linear,
    out: nn::Linear,
    spec: CropSpec,
    /// Outputs per crop: the offset's three, and the hand score's logit where scored.
    outputs: usize,
    /// The pass in ONNX Runtime, where inference runs there ([`CentreNet::use_onnx_runtime`]).
    ort: Option<OrtSingle>,
    /// Conv weights and activations in channels_last (on the CPU, as the pose network's):
    /// libtorch's NCHW max-pool and conv backward made a stage-1 step 1.3x slower.
    channels_last: bool,
}

impl Pass {
    /// Fresh weights under `name` (the prefix of its tensors in `centre.safetensors`), with a
    /// hand score where `scored`.
    fn new(config: &CentreConfig, spec: CropSpec, name: &str, scored: bool, device: Device) -> Self {
        let vs = nn::VarStore::new(device);
        let root = vs.root() / name;
        let conv3 = nn::ConvConfig { padding: 1, ..Default::default() };
        let mut c = 1;
        let strided = ConvLayout::Auto.resolve(device) == ConvLayout::ChannelsLast;
        let convs = config
            .channels
            .iter()
            .enumerate()
            .map(|(k, &o)| {
                let mut conv = nn::conv2d(&root / format!("conv{k}"), c, o, 3, conv3);
                if strided {
                    tch::no_grad(|| conv.ws.set_data(&channels_last(&conv.ws)));
                }
                c = o;
                conv
            })
            .collect();
        let side = (config.input_size >> config.channels.len()) as i64;
        let fc = nn::linear(&root / "fc", c * side * side, config.hidden, Default::default());
        let zero = nn::LinearConfig {
            ws_init: nn::Init::Const(0.0),
            bs_init: Some(nn::Init::Const(0.0)),
            bias: true,
        };
        let outputs = if scored { 4 } else { 3 };
        let out = nn::linear(&root / "out", config.hidden, outputs as i64, zero);
        Self { vs, convs, fc, out, spec, outputs, ort: None, channels_last: strided }
    }

    /// The pass as an ONNX graph in `mode` (fp32, calibration, int8 QDQ), op for op as
    /// [`Pass::forward`]: input `input` `[B, 1, S, S]`, output `offset` `[B, 3]` (half-cube
    /// units; `[B, 4]` with the hand score's logit last); initializers under `name`.
    fn onnx_graph(&self, name: &str, mode: Mode) -> Vec<u8> {
        let mut g = GraphBuilder::new(mode);
        let s = self.spec.size as i64;
        let mut x = g.input("input", [1, s, s]);
        for (k, c) in self.convs.iter().enumerate() {
            let layer = format!("{name}.conv{k}");
            x = onnx_block(&mut g, &x, c, &layer, 1);
        }
        let flat = g.pass("Flatten", &x, &[Attribute::Int("axis", 1)]);
        let fc = format!("{name}.fc");
        let h = onnx_linear(&mut g, &flat, &self.fc, &fc);
        let h = g.relu(&h, &fc);
        let y = onnx_linear(&mut g, &h, &self.out, &format!("{name}.out"));
        g.output(&y, "offset", self.outputs as i64);
        g.finish("handtree", "centre network pass: offset to the palm centre, half-cube units")
    }

    /// The pass's int8 graph, its activations' ranges calibrated on the crops of frames
    /// `depths[i]` around `centres[i]` (camera mm; those without depth left out).
    fn quantise(
        &self,
        name: &str,
        depths: &[&DepthImage],
        centres: &[[f64; 3]],
        camera: &CameraIntrinsics,
    ) -> Result<Vec<u8>, EngineError> {
        let (input, valid) = self.inputs(depths, centres, camera);
        let per = self.spec.size * self.spec.size;
        let input: Vec<f32> = input
            .chunks_exact(per)
            .zip(valid)
            .filter(|(_, v)| *v)
            .flat_map(|(c, _)| c.iter().copied())
            .collect();
        if input.is_empty() {
            return Err(EngineError::Runtime(format!("{name}: no calibration crop has depth")));
        }
        let ranges = calibrate_graph(&self.onnx_graph(name, Mode::Calibrate), self.spec.size as i64, &input)?;
        Ok(self.onnx_graph(name, Mode::Int8(ranges)))
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        self.forward_taped(x).0
    }

    /// [`Pass::forward`], the first block fused where the pass runs channels_last on the CPU
    /// ([`crate::first_block`], as the pose network's), with the tape that block's weight
    /// gradient comes from: call its `backward` after the loss's.
    fn forward_taped(&self, x: &Tensor) -> (Tensor, Option<FirstBlockTape>) {
        let mut convs = self.convs.iter();
        let first = self.convs.first().filter(|_| self.channels_last);
        let fused = first.and_then(|c| FirstBlock::for_conv(c, self.spec.size));
        let (mut h, tape) = match fused {
            Some(block) => {
                let (y, tape) = block.forward_conv(x, convs.next().expect("a first conv"));
                (y, Some(tape))
            }
            None if self.channels_last => (channels_last(x), None),
            None => (x.shallow_clone(), None),
        };
        for c in convs {
            // Pooled before the ReLU, as TreeNet::forward: the same values and gradients.
            h = h.apply(c).max_pool2d_default(2).relu();
        }
        (h.flatten(1, -1).apply(&self.fc).relu().apply(&self.out), tape)
    }

    /// The pass's outputs for the crops of frames `depth[i]` around `centres[i]` (camera mm):
    /// the offset in half-cube units, then the score's logit (NaN for an unscored pass); `None`
    /// for a centre without depth in front of the camera (no crop).
    fn run(
        &self,
        depths: &[&DepthImage],
        centres: &[[f64; 3]],
        camera: &CameraIntrinsics,
    ) -> Vec<Option<[f64; 4]>> {
        let s = self.spec.size;
        let (input, valid) = self.inputs(depths, centres, camera);
        let mut from_ort = Vec::new();
        let on_ort =
            self.ort.as_ref().is_some_and(|ort| match ort.run_into(&input, depths.len(), &mut from_ort) {
                Ok(()) => true,
                Err(e) => {
                    static SAID: std::sync::Once = std::sync::Once::new();
                    SAID.call_once(|| eprintln!("warning: {e}; the centre network continues on libtorch"));
                    false
                }
            });
        let out: Vec<f64> = if on_ort {
            from_ort.iter().map(|&v| v as f64).collect()
        } else {
            let x = Tensor::from_slice(&input).view([depths.len() as i64, 1, s as i64, s as i64]);
            let out = tch::no_grad(|| self.forward(&x.to_device(self.vs.device())))
                .to_device(Device::Cpu)
                .to_kind(Kind::Double);
            Vec::try_from(out.flatten(0, -1)).expect("f64 outputs")
        };
        out.chunks_exact(self.outputs)
            .zip(valid)
            .map(|(o, valid)| valid.then(|| std::array::from_fn(|k| o.get(k).copied().unwrap_or(f64::NAN))))
            .collect()
    }

    /// The network input (`[B, 1, S, S]` row-major) of the crops of frames `depth[i]` around
    /// `centres[i]` (camera mm), and whether each has one (a centre without depth in front of
    /// the camera has none: its input stays 0).
    fn inputs(
        &self,
        depths: &[&DepthImage],
        centres: &[[f64; 3]],
        camera: &CameraIntrinsics,
    ) -> (Vec<f32>, Vec<bool>) {
        let (spec, s) = (self.spec, self.spec.size);
        let mut input = vec![0.0f32; depths.len() * s * s];
        let mut crop = handtree_data::Sample::blank(spec).crop;
        let mut valid = vec![false; depths.len()];
        for (k, (depth, c)) in depths.iter().zip(centres.iter()).enumerate() {
            if let Ok(t) = CropTransform::new(*camera, *c, spec) {
                crop.fill(depth, t);
                network_input(&crop, &mut input[k * s * s..(k + 1) * s * s]);
                valid[k] = true;
            }
        }
        (input, valid)
    }

    /// `centres[i]` moved by this pass's offset for frame `depth[i]` (camera mm). A centre
    /// without depth in front of the camera (no crop) stays where it is.
    fn apply(&self, depths: &[&DepthImage], centres: &mut [[f64; 3]], camera: &CameraIntrinsics) {
        let half = self.spec.cube_mm / 2.0;
        let outputs = self.run(depths, centres, camera);
        for (c, o) in centres.iter_mut().zip(outputs) {
            if let Some(o) = o {
                *c = [c[0] + o[0] * half, c[1] + o[1] * half, c[2] + o[2] * half];
            }
        }
    }

    /// Trains on `set` for `config.steps` Adam steps (fewer where they would not end by
    /// `deadline`), batches drawn from `seed`. Returns the mean squared error (half-cube units)
    /// of the last 50 steps.
    fn train(
        &mut self,
        config: &CentreConfig,
        set: &CentreTrainingSet,
        seed: u64,
        deadline: Option<Instant>,
    ) -> Result<f64, tch::TchError> {
        let c = config;
        let mut steps = c.steps;
        let t0 = Instant::now();
        let s = c.input_size as i64;
        let n = set.len();
        let mut opt = nn::Adam::default().build(&self.vs, c.lr)?;
        let mut rng = Rng::stream(seed ^ 0xCE47_0E7E, 0);
        let (mut window, mut count) = (0.0, 0usize);
        let s2 = (s * s) as usize;
        let mut x = vec![0.0f32; c.batch * s2];
        let mut y = vec![0.0f32; c.batch * 3];
        // Scored: per sample, whether its offset is learnt, and the score's label and weight.
        let (mut w_offset, mut label, mut w_score) =
            (vec![0.0f32; c.batch], vec![0.0f32; c.batch], vec![0.0f32; c.batch]);
        let score_weight = c.score.as_ref().map_or(0.0, |s| s.weight);
        let device = self.vs.device();
        let mut step = 0;
        while step < steps {
            // A deadline fixes the steps once the speed is measured.
            if let (Some(deadline), PLAN_AFTER) = (deadline, step) {
                let per_step = t0.elapsed().as_secs_f64() / PLAN_AFTER as f64;
                let left = deadline.saturating_duration_since(Instant::now()).as_secs_f64();
                steps = steps.min(PLAN_AFTER + (left / per_step.max(1e-9)) as usize).max(PLAN_AFTER + 1);
            }
            // The learning rate drops tenfold for the last quarter.
            if step == steps * 3 / 4 {
                opt.set_lr(c.lr / 10.0);
            }
            for b in 0..c.batch {
                let i = (rng.next_u64() % n as u64) as usize;
                x[b * s2..(b + 1) * s2].copy_from_slice(&set.inputs[i * s2..(i + 1) * s2]);
                y[b * 3..b * 3 + 3].copy_from_slice(&set.targets[i]);
                w_offset[b] = f32::from(u8::from(set.learn_offset[i]));
                (label[b], w_score[b]) = match set.hand[i] {
                    Some(hand) => (f32::from(u8::from(hand)), 1.0),
                    None => (0.0, 0.0),
                };
            }
            let xt = Tensor::from_slice(&x).view([c.batch as i64, 1, s, s]).to_device(device);
            let yt = Tensor::from_slice(&y).view([c.batch as i64, 3]).to_device(device);
            let (out, first_block) = self.forward_taped(&xt);
            let loss = if self.outputs == 4 {
                // The offset where the palm is in the crop, plus the score's logistic loss
                // where the sample has a label; both averaged over the batch.
                let on = |v: &[f32]| Tensor::from_slice(v).to_device(device);
                let offset = (out.narrow(1, 0, 3) - yt).square().sum_dim_intlist(1, false, Kind::Float);
                let score = out.select(1, 3).binary_cross_entropy_with_logits::<Tensor>(
                    &on(&label),
                    None,
                    None,
                    tch::Reduction::None,
                );
                (offset * on(&w_offset)).mean(Kind::Float)
                    + (score * on(&w_score)).mean(Kind::Float) * score_weight
            } else {
                (out - yt).square().sum_dim_intlist(1, false, Kind::Float).mean(Kind::Float)
            };
            opt.zero_grad();
            loss.backward();
            if let Some(tape) = &first_block {
                tape.backward();
            }
            opt.step();
            if step + 50 >= steps {
                window += loss.double_value(&[]);
                count += 1;
            }
            step += 1;
        }
        Ok(window / count.max(1) as f64)
    }
}

/// Steps a pass with a deadline trains before it fixes its step count from their speed.
const PLAN_AFTER: usize = 20;

/// The tensor prefixes of the two passes in `centre.safetensors`.
const COARSE: &str = "centre";
const FINE: &str = "centre_fine";

impl CentreNet {
    /// Fresh weights from libtorch's generator (seed it first for determinism).
    pub fn new(config: &CentreConfig, device: Device) -> Self {
        let coarse = Pass::new(config, config.crop_spec(), COARSE, config.score.is_some(), device);
        let fine = config.fine_spec().map(|spec| Pass::new(config, spec, FINE, false, device));
        Self { coarse, fine, config: config.clone(), ort: None }
    }

    /// A copy with weights of its own, for another thread (libtorch's tensors may move between
    /// threads but not be shared), and sessions of its own with `ort_threads` intra-op threads
    /// where this one runs on ONNX Runtime. Its fresh weights are drawn, then overwritten, as
    /// [`CentreNet::load`]'s are.
    pub fn try_clone(&self, ort_threads: usize) -> Result<Self, EngineError> {
        let mut copy = Self::new(&self.config, self.coarse.vs.device());
        tch::no_grad(|| {
            for ((name, mut to), (from_name, from)) in copy.variables().into_iter().zip(self.variables()) {
                assert_eq!(name, from_name, "the same configuration names the same tensors");
                to.copy_(&from);
            }
        });
        if let Some(on) = &self.ort {
            copy.use_onnx_runtime(ort_threads, on.int8.clone())?;
        }
        Ok(copy)
    }

    /// The configuration.
    pub fn config(&self) -> &CentreConfig {
        &self.config
    }

    /// Runs the passes' inference in ONNX Runtime, `threads` intra-op threads each, so that
    /// inference starts no libtorch thread pool: fp32 graphs of the weights (the offsets agree
    /// with libtorch's to fp32 rounding), or the `int8` graphs of [`CentreNet::quantise`].
    pub fn use_onnx_runtime(&mut self, threads: usize, int8: Option<CentreInt8>) -> Result<(), EngineError> {
        let graphs = [
            (Some(&mut self.coarse), COARSE, int8.as_ref().map(|q| &q.coarse)),
            (self.fine.as_mut(), FINE, int8.as_ref().and_then(|q| q.fine.as_ref())),
        ];
        for (pass, name, quantised) in graphs {
            let Some(pass) = pass else { continue };
            let size = pass.spec.size as i64;
            pass.ort = Some(match (&int8, quantised) {
                (None, _) => OrtSingle::from_bytes(&pass.onnx_graph(name, Mode::Float), size, threads)?,
                (Some(_), Some(bytes)) => OrtSingle::from_bytes(bytes, size, threads)
                    .map_err(|e| EngineError::Runtime(format!("the {name} pass's int8 graph: {e}")))?,
                (Some(_), None) => {
                    return Err(EngineError::Runtime(format!("the int8 graphs lack the {name} pass")));
                }
            });
        }
        self.ort = Some(OnOrt { int8 });
        Ok(())
    }

    /// The passes' int8 graphs, each calibrated (min/max) on the crops it reads at inference:
    /// the coarse pass's around each of frame `calibration[i]`'s candidate centres (camera mm,
    /// the first [`CentreConfig::candidates`], as it trains), the fine pass's around the
    /// centres the passes before it give (on the engine the network runs on now).
    pub fn quantise(
        &self,
        calibration: &[(&DepthImage, &[[f64; 3]])],
        camera: &CameraIntrinsics,
    ) -> Result<CentreInt8, EngineError> {
        let (depths, centres) = self.each_candidate(calibration);
        let coarse = self.coarse.quantise(COARSE, &depths, &centres, camera)?;
        let fine = match &self.fine {
            None => None,
            Some(fine) => {
                let chosen = self.choose(calibration, camera);
                let frames: Vec<(&DepthImage, [f64; 3])> =
                    calibration.iter().zip(chosen).map(|((d, c), k)| (*d, c[k])).collect();
                let mut passes = self.refine_each_pass(&frames, camera, self.config.fine_passes());
                passes.pop();
                let (mut depths, mut centres) = (Vec::new(), Vec::new());
                for pass in passes {
                    depths.extend(frames.iter().map(|(d, _)| *d));
                    centres.extend(pass);
                }
                Some(fine.quantise(FINE, &depths, &centres, camera)?)
            }
        };
        Ok(CentreInt8 { coarse, fine })
    }

    /// Whether the passes run on their int8 graphs.
    pub fn is_int8(&self) -> bool {
        self.ort.as_ref().is_some_and(|o| o.int8.is_some())
    }

    /// Runs the passes' inference on libtorch.
    pub fn use_libtorch(&mut self) {
        self.ort = None;
        self.coarse.ort = None;
        if let Some(f) = &mut self.fine {
            f.ort = None;
        }
    }

    /// Whether the coarse pass scores candidates ([`ScoreConfig`]).
    pub fn scores(&self) -> bool {
        self.coarse.outputs == 4
    }

    /// Which candidate each frame's hand is refined from: of frame `depth[i]`'s candidate
    /// centres `candidates[i]` (camera mm; the blob rules' choice first, as
    /// `handtree_core::hand_candidates_with` gives them; at least one), among the first
    /// [`CentreConfig::candidates`], the index of the one the hand score rates highest; without a
    /// score, 0.
    pub fn choose(&self, frames: &[(&DepthImage, &[[f64; 3]])], camera: &CameraIntrinsics) -> Vec<usize> {
        if !self.scores() {
            return vec![0; frames.len()];
        }
        let most = self.config.candidates().total();
        let capped: Vec<(&DepthImage, &[[f64; 3]])> =
            frames.iter().map(|(d, c)| (*d, &c[..c.len().min(most)])).collect();
        self.score_each(&capped, camera).iter().map(|s| highest(s)).collect()
    }

    /// [`CentreNet::choose`], searching the scene where the configuration says so
    /// ([`ScoreConfig::search_mm`]): each frame's candidates (camera mm) are cut to the first
    /// [`CentreConfig::candidates`], and where none of them scores as the hand, the scene's places
    /// (found with `params`' depth limits) are scored and those that score as the hand appended;
    /// the best scored of all is taken. With `keep_first` (the live tracker's followed hand
    /// first), a first candidate that scores as the hand (a logit of 0 or more) is taken
    /// whatever the others score: a hand once followed gives way only where it no longer looks
    /// like one. Returns the index of the chosen place in each frame's (now extended)
    /// candidates.
    pub fn choose_searching(
        &self,
        frames: &mut [(&DepthImage, Vec<[f64; 3]>)],
        camera: &CameraIntrinsics,
        params: &CentreParams,
        scratch: &mut CentreScratch,
        keep_first: bool,
    ) -> Vec<usize> {
        let search = self.config.score.as_ref().map_or(0.0, |s| s.search_mm);
        // Nothing to choose: no score, or one candidate each and no search.
        if !self.scores() || (search <= 0.0 && frames.iter().all(|(_, c)| c.len() <= 1)) {
            return vec![0; frames.len()];
        }
        let most = self.config.candidates().total();
        frames.iter_mut().for_each(|(_, c)| c.truncate(most));
        let first: Vec<(&DepthImage, &[[f64; 3]])> = frames.iter().map(|(d, c)| (*d, &c[..])).collect();
        let mut scores = self.score_each(&first, camera);
        // The frames none of whose candidates is taken for the hand, with the scene's places.
        let lost: Vec<usize> =
            (0..frames.len()).filter(|&i| search > 0.0 && scores[i].iter().all(|&s| s < 0.0)).collect();
        let places: Vec<Vec<[f64; 3]>> = lost
            .iter()
            .map(|&i| scene_places_with(frames[i].0, camera, params, scratch, search, SEARCH_PLACES))
            .collect();
        let asked: Vec<(&DepthImage, &[[f64; 3]])> =
            lost.iter().zip(&places).map(|(&i, p)| (frames[i].0, &p[..])).collect();
        let found = self.score_each(&asked, camera);
        for ((&i, p), s) in lost.iter().zip(places).zip(found) {
            // Only a place scored as the hand: where none is, the best candidate stays.
            let keep: Vec<usize> = (0..p.len()).filter(|&k| s[k] >= 0.0).collect();
            frames[i].1.extend(keep.iter().map(|&k| p[k]));
            scores[i].extend(keep.iter().map(|&k| s[k]));
        }
        scores
            .iter()
            .map(|s| if keep_first && s.first().is_some_and(|&f| f >= 0.0) { 0 } else { highest(s) })
            .collect()
    }

    /// The hand score (a logit: above 0, more likely the hand than not) of every candidate centre
    /// of every frame (camera mm), `-inf` where its crop holds no reading; empty rows without a
    /// score. What [`CentreNet::choose`] ranks.
    pub fn score_each(
        &self,
        frames: &[(&DepthImage, &[[f64; 3]])],
        camera: &CameraIntrinsics,
    ) -> Vec<Vec<f64>> {
        if !self.scores() {
            return vec![Vec::new(); frames.len()];
        }
        let (depths, centres): (Vec<&DepthImage>, Vec<[f64; 3]>) =
            frames.iter().flat_map(|(depth, cands)| cands.iter().map(move |c| (*depth, *c))).unzip();
        let mut outputs = self.coarse.run(&depths, &centres, camera).into_iter();
        frames
            .iter()
            .map(|(_, cands)| {
                outputs.by_ref().take(cands.len()).map(|o| o.map_or(f64::NEG_INFINITY, |o| o[3])).collect()
            })
            .collect()
    }

    /// Each frame's first [`CentreConfig::candidates`] candidate centres as (frame, centre)
    /// columns, the coarse pass's batch over `frames`' candidates.
    fn each_candidate<'a>(
        &self,
        frames: &[(&'a DepthImage, &[[f64; 3]])],
    ) -> (Vec<&'a DepthImage>, Vec<[f64; 3]>) {
        let most = self.config.candidates().total();
        frames.iter().flat_map(|(depth, cands)| cands.iter().take(most).map(move |c| (*depth, *c))).unzip()
    }

    /// Refined centres (camera mm) of frames `depth[i]` from their coarse estimates: the coarse
    /// pass, then the fine pass `fine.passes` times.
    pub fn refine(&self, frames: &[(&DepthImage, [f64; 3])], camera: &CameraIntrinsics) -> Vec<[f64; 3]> {
        self.refine_each_pass(frames, camera, self.config.fine_passes()).pop().unwrap_or_default()
    }

    /// The centres after each pass: the coarse pass's, then those of `fine_passes` fine passes
    /// (none without a fine pass), for measuring what each pass adds.
    pub fn refine_each_pass(
        &self,
        frames: &[(&DepthImage, [f64; 3])],
        camera: &CameraIntrinsics,
        fine_passes: usize,
    ) -> Vec<Vec<[f64; 3]>> {
        if frames.is_empty() {
            return vec![Vec::new()];
        }
        let depths: Vec<&DepthImage> = frames.iter().map(|(d, _)| *d).collect();
        let mut centres: Vec<[f64; 3]> = frames.iter().map(|(_, c)| *c).collect();
        self.coarse.apply(&depths, &mut centres, camera);
        let mut each = vec![centres.clone()];
        if let Some(fine) = &self.fine {
            for _ in 0..fine_passes {
                fine.apply(&depths, &mut centres, camera);
                each.push(centres.clone());
            }
        }
        each
    }

    /// Trains the coarse pass on `coarse` (crops around the depth-only estimates) and, where
    /// configured, the fine pass on `fine` (crops around jittered palm centres), for the
    /// configured steps each, batches drawn from `seed`. Returns each pass's mean squared error
    /// (half-cube units) over its last 50 steps.
    pub fn train(
        &mut self,
        coarse: &CentreTrainingSet,
        fine: &CentreTrainingSet,
        seed: u64,
        deadline: Option<Instant>,
    ) -> Result<(f64, Option<f64>), tch::TchError> {
        let c = &self.config;
        // With a fine pass, the coarse one may use half of the time left.
        let coarse_deadline = match (deadline, &self.fine) {
            (Some(d), Some(_)) => Some(Instant::now() + d.saturating_duration_since(Instant::now()) / 2),
            (d, _) => d,
        };
        let coarse_mse = self.coarse.train(c, coarse, seed, coarse_deadline)?;
        let fine_mse = match &mut self.fine {
            Some(pass) if !fine.is_empty() => Some(pass.train(c, fine, seed ^ 0xF1AE, deadline)?),
            _ => None,
        };
        Ok((coarse_mse, fine_mse))
    }

    /// Every parameter of both passes by its name in `centre.safetensors` (shared tensors: writing
    /// them changes the network).
    pub fn variables(&self) -> Vec<(String, Tensor)> {
        let mut named: Vec<(String, Tensor)> = self.coarse.vs.variables().into_iter().collect();
        if let Some(f) = &self.fine {
            named.extend(f.vs.variables());
        }
        named.sort_by(|a, b| a.0.cmp(&b.0));
        named
    }

    /// Writes the weights of both passes (safetensors, atomically).
    pub fn save(&self, path: &Path) -> Result<(), crate::TrainError> {
        crate::run_dir::write_tensors_atomic(path, &self.variables())
    }

    /// Reads weights written by [`CentreNet::save`] for `config`.
    pub fn load(config: &CentreConfig, path: &Path, device: Device) -> Result<Self, String> {
        let net = Self::new(config, device);
        let tensors: std::collections::HashMap<String, Tensor> = Tensor::read_safetensors(path)
            .map_err(|e| format!("{}: {e}", path.display()))?
            .into_iter()
            .collect();
        tch::no_grad(|| {
            for (name, mut p) in net.variables() {
                let t = tensors.get(&name).ok_or_else(|| format!("{}: no tensor {name}", path.display()))?;
                if t.size() != p.size() {
                    return Err(format!(
                        "{}: {name} has shape {:?}, expected {:?}",
                        path.display(),
                        t.size(),
                        p.size()
                    ));
                }
                p.copy_(t);
            }
            Ok(())
        })?;
        Ok(net)
    }
}

/// Coarse crops and their target offsets, in memory.
#[derive(Debug, Clone, Default)]
pub struct CentreTrainingSet {
    /// `[N, S_c, S_c]` normalised coarse crops.
    pub inputs: Vec<f32>,
    /// `[N]` (palm centre - coarse estimate) / half the coarse cube.
    pub targets: Vec<[f32; 3]>,
    /// `[N]` whether a scored pass learns the sample's offset: false for a candidate whose crop
    /// does not hold the palm centre (another blob; its offset would teach a jump the crop
    /// cannot show). An unscored pass learns every offset.
    pub learn_offset: Vec<bool>,
    /// `[N]` the hand score's label (hand, not hand), `None` where it is not trained.
    pub hand: Vec<Option<bool>>,
}

impl CentreTrainingSet {
    /// Samples.
    pub fn len(&self) -> usize {
        self.targets.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.targets.is_empty()
    }

    /// Appends one frame: its coarse crop around `coarse` and the offset to `palm` (camera mm).
    pub fn push(&mut self, crop: &Crop, coarse: [f64; 3], palm: [f64; 3]) {
        self.push_labelled(crop, coarse, palm, true, None);
    }

    /// Appends one candidate of a frame for a scored pass: its crop around `at` (camera mm), the
    /// offset to `palm`, learnt where the palm lies inside the crop's cube, and the score's label
    /// by the candidate's distance from the palm ([`ScoreConfig`]).
    pub fn push_candidate(&mut self, crop: &Crop, at: [f64; 3], palm: [f64; 3], score: &ScoreConfig) {
        let half = crop.transform().spec().cube_mm / 2.0;
        let inside = (0..3).all(|k| (palm[k] - at[k]).abs() <= half);
        let d = (0..3).map(|k| (palm[k] - at[k]).powi(2)).sum::<f64>().sqrt();
        let hand = if d <= score.hand_mm {
            Some(true)
        } else if d > score.not_hand_mm {
            Some(false)
        } else {
            None
        };
        self.push_labelled(crop, at, palm, inside, hand);
    }

    fn push_labelled(
        &mut self,
        crop: &Crop,
        at: [f64; 3],
        palm: [f64; 3],
        learn_offset: bool,
        hand: Option<bool>,
    ) {
        let half = crop.transform().spec().cube_mm / 2.0;
        let s2 = crop.size() * crop.size();
        let start = self.inputs.len();
        self.inputs.resize(start + s2, 0.0);
        network_input(crop, &mut self.inputs[start..]);
        self.targets.push(std::array::from_fn(|k| ((palm[k] - at[k]) / half) as f32));
        self.learn_offset.push(learn_offset);
        self.hand.push(hand);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// On the CPU a pass runs its first block fused, with the values of libtorch's conv, pool
    /// and ReLU and the first conv's gradient from the tape.
    #[test]
    fn a_pass_runs_its_first_block_fused() {
        let config = CentreConfig::default();
        let pass = Pass::new(&config, config.crop_spec(), COARSE, true, Device::Cpu);
        let s = config.input_size as i64;
        let x = Tensor::rand([3, 1, s, s], (Kind::Float, Device::Cpu));
        let (fused, tape) = pass.forward_taped(&x);
        let tape = tape.expect("fused on the CPU");
        let mut h = channels_last(&x);
        for c in &pass.convs {
            h = h.apply(c).max_pool2d_default(2).relu();
        }
        let plain = h.flatten(1, -1).apply(&pass.fc).relu().apply(&pass.out);
        let diff = (&fused - &plain).abs().max().double_value(&[]);
        assert!(diff < 1e-5, "fused and plain differ by {diff}");
        let w = &pass.convs[0].ws;
        plain.sum(Kind::Float).backward();
        let want = w.grad().copy();
        let _ = w.grad().zero_();
        fused.sum(Kind::Float).backward();
        tape.backward();
        let scale = want.abs().max().double_value(&[]).max(1e-9);
        let diff = (w.grad() - &want).abs().max().double_value(&[]) / scale;
        assert!(diff < 1e-3, "the first conv's gradient differs by {diff} of its largest value");
    }

    /// The cap leaves out the offsets longer than it (the estimate on another blob); 0 keeps all;
    /// a negative or infinite cap is refused.
    #[test]
    fn the_jitter_cap_leaves_out_the_lost_centres() {
        let measured = [[3.0, 4.0, 0.0], [30.0, 40.0, 0.0], [0.0, 0.0, 120.0]];
        let all = CentreConfig::default();
        assert_eq!(all.jitter_offsets(&measured).len(), 3);
        let capped = CentreConfig { jitter_max_mm: 50.0, ..CentreConfig::default() };
        assert_eq!(capped.jitter_offsets(&measured), vec![[3.0, 4.0, 0.0], [30.0, 40.0, 0.0]]);
        for bad in [-1.0, f64::INFINITY, f64::NAN] {
            let e = CentreConfig { jitter_max_mm: bad, ..CentreConfig::default() }.validate().unwrap_err();
            assert!(e.contains("centre.jitter_max_mm"), "{e}");
        }
    }

    #[test]
    fn default_config_validates_and_bad_sizes_are_named() {
        CentreConfig::default().validate().unwrap();
        let c = CentreConfig { input_size: 60, ..Default::default() };
        assert!(c.validate().unwrap_err().contains("centre.input_size 60"));
    }

    /// A network small enough to fit a constant in 300 steps.
    fn small(fine: Option<FineConfig>) -> CentreConfig {
        CentreConfig {
            input_size: 16,
            channels: vec![4],
            hidden: 8,
            steps: 300,
            batch: 8,
            lr: 1e-2,
            fine,
            ..Default::default()
        }
    }

    /// The net learns a constant offset from blank crops, and `refine` adds it in mm.
    #[test]
    fn learns_an_offset_and_refine_applies_it_in_mm() {
        tch::manual_seed(3);
        let config = small(None);
        let mut net = CentreNet::new(&config, Device::Cpu);
        let img = DepthImage::from_mm(64, 48, vec![500.0; 64 * 48]);
        let cam = CameraIntrinsics::MSRA;
        let coarse = [0.0, 0.0, 520.0];
        let crop = Crop::new(&img, CropTransform::new(cam, coarse, config.crop_spec()).unwrap());
        let mut set = CentreTrainingSet::default();
        for _ in 0..4 {
            set.push(&crop, coarse, [20.0, -10.0, 540.0]);
        }
        let (mse, _) = net.train(&set, &CentreTrainingSet::default(), 1, None).unwrap();
        assert!(mse < 1e-4, "{mse}");
        let r = net.refine(&[(&img, coarse)], &cam)[0];
        assert!(
            (r[0] - 20.0).abs() < 2.0 && (r[1] + 10.0).abs() < 2.0 && (r[2] - 540.0).abs() < 2.0,
            "{r:?}"
        );
    }

    /// The fine pass trains on its own crops (around jittered centres), runs after the coarse
    /// pass, `passes` times, each around the previous output, and both passes' weights go
    /// through one file.
    #[test]
    fn the_fine_pass_refines_the_coarse_output_and_saves_with_it() {
        tch::manual_seed(4);
        let config =
            small(Some(FineConfig { cube_mm: 200.0, jitter_mm: 5.0, passes: 2, crops_per_frame: 1 }));
        let mut net = CentreNet::new(&config, Device::Cpu);
        let img = DepthImage::from_mm(64, 48, vec![500.0; 64 * 48]);
        let cam = CameraIntrinsics::MSRA;
        let coarse = [0.0, 0.0, 520.0];
        let crop = Crop::new(&img, CropTransform::new(cam, coarse, config.crop_spec()).unwrap());
        let mut coarse_set = CentreTrainingSet::default();
        coarse_set.push(&crop, coarse, [20.0, -10.0, 540.0]);
        // The fine pass learns a constant 4 mm step along x from its (blank, flat) crops.
        let at = [20.0, -10.0, 540.0];
        let fine_crop = Crop::new(&img, CropTransform::new(cam, at, config.fine_spec().unwrap()).unwrap());
        let mut fine_set = CentreTrainingSet::default();
        fine_set.push(&fine_crop, at, [24.0, -10.0, 540.0]);
        let (coarse_mse, fine_mse) = net.train(&coarse_set, &fine_set, 1, None).unwrap();
        assert!(coarse_mse < 1e-4 && fine_mse.unwrap() < 1e-4, "{coarse_mse} {fine_mse:?}");
        let each = net.refine_each_pass(&[(&img, coarse)], &cam, 2);
        assert_eq!(each.len(), 3, "coarse, then two fine passes");
        let want = [[20.0, -10.0, 540.0], [24.0, -10.0, 540.0], [28.0, -10.0, 540.0]];
        for (got, want) in each.iter().map(|c| c[0]).zip(want) {
            assert!((0..3).all(|k| (got[k] - want[k]).abs() < 1.0), "{got:?} vs {want:?}");
        }
        assert_eq!(net.refine(&[(&img, coarse)], &cam)[0], each[2][0]);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("centre.safetensors");
        net.save(&path).unwrap();
        let loaded = CentreNet::load(&config, &path, Device::Cpu).unwrap();
        assert_eq!(loaded.refine(&[(&img, coarse)], &cam), net.refine(&[(&img, coarse)], &cam));
        // A run folder from before the fine pass: its config has no `fine`, its file only the
        // coarse pass; it loads as the coarse pass alone. A config asking for a fine pass
        // refuses such a file, naming the missing tensor.
        let old = CentreConfig { fine: None, ..config.clone() };
        let text = toml::to_string(&old).unwrap();
        assert!(!text.lines().any(|l| l.starts_with("[fine") || l.starts_with("fine")), "{text}");
        let parsed: CentreConfig = toml::from_str(&text).unwrap();
        assert_eq!(parsed.fine, None);
        let coarse_only = CentreNet::new(&old, Device::Cpu);
        coarse_only.save(&path).unwrap();
        CentreNet::load(&old, &path, Device::Cpu).unwrap();
        let e = CentreNet::load(&config, &path, Device::Cpu).unwrap_err();
        assert!(e.contains("no tensor centre_fine."), "{e}");
    }

    /// The hand score learns which crop holds the hand (a square of readings) and which does
    /// not (an empty stretch of the frame), `choose` takes the hand's candidate wherever it is
    /// offered, the score goes through the weights file, and a configuration without a score
    /// refuses a scored file.
    #[test]
    fn the_hand_score_tells_the_hand_from_another_place_and_choose_takes_it() {
        tch::manual_seed(6);
        let score = ScoreConfig { search_mm: 60.0, ..ScoreConfig::default() };
        let config = CentreConfig { cube_mm: 100.0, score: Some(score), ..small(None) };
        let cam = CameraIntrinsics::MSRA;
        let mut img = DepthImage::zeros(160, 120);
        for v in 40..70 {
            for u in 10..40 {
                img.pixels_mut()[v * 160 + u] = 500.0;
            }
        }
        let hand = cam.uvd_to_xyz([25.0, 55.0, 500.0]);
        let elsewhere = cam.uvd_to_xyz([130.0, 55.0, 500.0]);
        let crop = |at| Crop::new(&img, CropTransform::new(cam, at, config.crop_spec()).unwrap());
        let mut set = CentreTrainingSet::default();
        let score = config.score.clone().unwrap();
        set.push_candidate(&crop(hand), hand, hand, &score);
        set.push_candidate(&crop(elsewhere), elsewhere, hand, &score);
        assert_eq!(set.hand, vec![Some(true), Some(false)]);
        assert_eq!(set.learn_offset, vec![true, false], "the palm is outside the second crop's cube");
        let mut net = CentreNet::new(&config, Device::Cpu);
        assert!(net.scores());
        net.train(&set, &CentreTrainingSet::default(), 1, None).unwrap();
        let frames = |c: &[[f64; 3]]| net.choose(&[(&img, c)], &cam)[0];
        assert_eq!(frames(&[elsewhere, hand]), 1);
        assert_eq!(frames(&[hand, elsewhere]), 0);
        // Offered only the empty stretch (not a hand), the search appends the scene's places,
        // the square's among them, and takes one scored as the hand; offered the hand, it
        // searches nothing; a run that does not search keeps its one candidate.
        let s = net.score_each(&[(&img, &[hand, elsewhere][..])], &cam).remove(0);
        assert!(s[0] >= 0.0 && s[1] < 0.0, "{s:?}");
        let (p, mut scratch) = (CentreParams::default(), CentreScratch::default());
        let mut offered = [(&img, vec![elsewhere])];
        let k = net.choose_searching(&mut offered, &cam, &p, &mut scratch, false)[0];
        let found = &offered[0].1;
        assert!(found.len() > 1 && k >= 1, "{found:?}, chose {k}");
        assert!(handtree_core::distance(found[k], hand) < 60.0, "{:?} for the square at {hand:?}", found[k]);
        let mut offered = [(&img, vec![hand])];
        assert_eq!(net.choose_searching(&mut offered, &cam, &p, &mut scratch, false), vec![0]);
        assert_eq!(offered[0].1, vec![hand]);
        // A followed hand first (`keep_first`) is kept while it scores as a hand, though a place
        // beside it scores higher; one that does not score as a hand gives way.
        let beside = cam.uvd_to_xyz([22.0, 55.0, 500.0]);
        let both = net.score_each(&[(&img, &[hand, beside][..])], &cam).remove(0);
        assert!(both.iter().all(|&b| b >= 0.0) && both[0] != both[1], "{both:?}");
        let (low, high) = if both[0] < both[1] { (hand, beside) } else { (beside, hand) };
        for (keep, expect) in [(false, 1), (true, 0)] {
            let mut offered = [(&img, vec![low, high])];
            assert_eq!(
                net.choose_searching(&mut offered, &cam, &p, &mut scratch, keep),
                vec![expect],
                "{keep}"
            );
        }
        let mut offered = [(&img, vec![elsewhere, hand])];
        assert_eq!(net.choose_searching(&mut offered, &cam, &p, &mut scratch, true), vec![1]);
        let plain = CentreConfig { score: Some(ScoreConfig::default()), ..config.clone() };
        let saved = tempfile::tempdir().unwrap();
        net.save(&saved.path().join("c.safetensors")).unwrap();
        let no_search = CentreNet::load(&plain, &saved.path().join("c.safetensors"), Device::Cpu).unwrap();
        let mut offered = [(&img, vec![elsewhere])];
        assert_eq!(no_search.choose_searching(&mut offered, &cam, &p, &mut scratch, false), vec![0]);
        assert_eq!(offered[0].1, vec![elsewhere]);
        // A copy for another thread refines and chooses as the original does, bit for bit.
        let copy = net.try_clone(1).unwrap();
        let probe = [(&img, hand), (&img, elsewhere)];
        assert_eq!(copy.refine(&probe, &cam), net.refine(&probe, &cam));
        assert_eq!(copy.choose(&[(&img, &[elsewhere, hand][..])], &cam), vec![1]);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("centre.safetensors");
        net.save(&path).unwrap();
        let loaded = CentreNet::load(&config, &path, Device::Cpu).unwrap();
        assert_eq!(loaded.choose(&[(&img, &[elsewhere, hand][..])], &cam), vec![1]);
        let unscored = CentreConfig { score: None, ..config.clone() };
        let e = CentreNet::load(&unscored, &path, Device::Cpu).unwrap_err();
        assert!(e.contains("centre.out.") && e.contains("expected [3"), "{e}");
        // Without a score the rules' choice stays.
        let rules = CentreNet::new(&unscored, Device::Cpu);
        assert_eq!(rules.choose(&[(&img, &[elsewhere, hand][..])], &cam), vec![0]);
        assert_eq!(unscored.candidates(), Candidates::RULES);
    }

    /// A pass with a deadline trains the steps that fit it, not its configured count.
    #[test]
    fn a_deadline_cuts_the_steps_to_what_fits() {
        let config = CentreConfig { steps: 100_000, fine: None, ..CentreConfig::default() };
        let mut net = CentreNet::new(&config, Device::Cpu);
        let spec = config.crop_spec();
        let mut set = CentreTrainingSet::default();
        let crop = handtree_data::Sample::blank(spec).crop;
        for k in 0..8 {
            set.push(&crop, [0.0, 0.0, 500.0], [k as f64, 0.0, 500.0]);
        }
        let t0 = Instant::now();
        let deadline = t0 + std::time::Duration::from_millis(800);
        net.train(&set, &CentreTrainingSet::default(), 1, Some(deadline)).unwrap();
        let took = t0.elapsed().as_secs_f64();
        // 100,000 steps take over half an hour on 2 cores; a cut pass trains the 20 steps that
        // measure its speed and what fits after them (10 s for those 20 on a loaded host).
        assert!(took < 60.0, "100,000 steps were cut to the 0.8 s budget: {took:.1} s");
    }
}
