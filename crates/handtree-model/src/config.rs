//! A run's configuration as data (TOML): the network (tree topology, widths, heads), the loss
//! weights, training hyper-parameters and the data. Presets `paper` and `cpu`, and the paper's
//! baselines and ablation methods as variants of them.

use std::path::PathBuf;

use handtree_core::{Dataset, DynamicsParams, JointLayout};

use crate::centre_net::CentreConfig;
pub use crate::model_config::{
    Architecture, MAX_RECENTRE, MAX_TURNS, ModelConfig, PalmHead, TreeNode, ViewpointPalm, check_turns,
};
use crate::precision::{ConvLayout, Precision};
use handtree_data::augment::{AugmentConfig, AugmentMode};
use handtree_data::synth::protocol::Protocol;
use handtree_data::{SynthConfig, UnreadableFrames};
use serde::{Deserialize, Serialize};

/// Weights of the loss terms (paper eq. 1, on terms in mm^2, mm and cosines; see `loss.rs`) and
/// the dynamics thresholds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossConfig {
    /// lambda_1: local poses, summed squared error (mm^2).
    pub local: f64,
    /// lambda_2: global pose, summed squared error (mm^2).
    pub global: f64,
    /// lambda_3: appearance hinge (mm).
    pub appearance: f64,
    /// lambda_4: hand dynamics (cosines).
    pub dynamics: f64,
    /// Weight of the viewpoint quaternion's squared error, on the objective's scale (the paper
    /// gives none).
    pub viewpoint: f64,
    /// Thresholds of L_dyn.
    #[serde(default)]
    pub dynamics_params: DynamicsParams,
    /// The pose the constraints (L_app, L_dyn) act on; runs from before the setting: `fused`.
    #[serde(default)]
    pub constrain: Constrained,
}

/// Which predicted pose L_app and L_dyn act on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Constrained {
    /// The fused global pose where the model has one (methods 4-7), else the local poses
    /// averaged joint by joint (so a palm joint's gradient is split among the heads that
    /// output it).
    #[default]
    Fused,
    /// The paper's reading of section 3.2: L_app summed over the m joints of every local
    /// branch, each output on its own; L_dyn on the fingers as their branches output them
    /// (a root also output by the palm branch averaged with it).
    Branches,
}

/// Optimisation and bookkeeping.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Seed of everything: weights, data, dropout.
    pub seed: u64,
    /// Samples per step.
    pub batch: usize,
    /// Total steps.
    pub steps: usize,
    /// Initial learning rate.
    pub lr: f64,
    /// Steps at which the learning rate is multiplied by `lr_gamma`.
    pub lr_steps: Vec<usize>,
    /// Learning-rate factor at each of `lr_steps`.
    pub lr_gamma: f64,
    /// SGD momentum.
    pub momentum: f64,
    /// L2 weight decay (the paper's 0.0005, applied on our loss scale: see docs/training.md).
    pub weight_decay: f64,
    /// Decay the biases too (the default of the paper's MatConvNet DagNN, and of runs from before
    /// the setting); false decays weights only.
    #[serde(default = "yes")]
    pub decay_biases: bool,
    /// Gradients are rescaled to at most this global norm (0: off).
    pub clip_grad_norm: f64,
    /// Steps between checkpoints.
    pub checkpoint_every: usize,
    /// Steps between validations.
    pub eval_every: usize,
    /// Held-out samples scored at each validation.
    pub val_samples: usize,
    /// Data worker threads.
    pub workers: usize,
    /// libtorch intra-op threads (0: libtorch's default).
    pub threads: usize,
    /// Stop after this many minutes of training even if steps remain (0: no limit).
    pub minutes: f64,
    /// Plan `steps` from `minutes`: after a few steps the run measures its speed and fixes its
    /// step count (and scales `lr_steps` with it) so that training fills the budget on this
    /// machine, as loaded as it is. The plan is written back into the run's config.toml.
    #[serde(default)]
    pub plan_from_minutes: bool,
    /// The pose network's training arithmetic (`auto`: bf16 where the CPU has it; see
    /// [`crate::precision`]). A new run writes the resolved `fp32` or `bf16` into its
    /// config.toml, so that a resume computes as the run began; a config without the key
    /// (runs from before the setting) trains in fp32.
    #[serde(default)]
    pub precision: Precision,
    /// The convolutions' memory layout on the CPU ([`ConvLayout`]; speed only).
    #[serde(default)]
    pub conv_layout: ConvLayout,
    /// A trained run folder (or a shipped model, its `SHA256SUMS` checked) the run starts from
    /// (`train --init-from`): its pose network's weights and palm template, with zeroed momentum
    /// and this run's schedule, and its centre network where that was trained on this run's
    /// data, seed and centre settings (`centre.jitter_max_mm` aside, which only picks among its
    /// offsets), else stage 1 trains one. Fine-tuning: a shipped model on other crops, a dataset
    /// from synthetic pre-training. Absent (the default, left out of files): weights from the
    /// seed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_from: Option<std::path::PathBuf>,
    /// Stochastic weight averaging (Izmailov et al., 2018; PyTorch's `swa_utils.AveragedModel`):
    /// from this step on, the run keeps the running mean of the pose network's weights at each
    /// checkpoint (every step `>= average_from` that is a multiple of `checkpoint_every`, and the
    /// last), carried in the checkpoint, and its final weights (`model.safetensors`) are that
    /// mean. Meant for the low-rate steps after the last `lr_steps` drop. 0 (the default, left out
    /// of files): the weights of the last step. A step number like `lr_steps`: a plan from
    /// `minutes` or a moved end keeps its fraction of the run while it is ahead.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub average_from: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

fn yes() -> bool {
    true
}

impl TrainConfig {
    /// Fixes the plan at `step`: `seconds_left` of budget at `seconds_per_step` (5 % kept for
    /// validation and checkpoints). The run plans once after its first steps and revises the
    /// plan as its speed changes (a host that slows down, or speeds up); `lr_steps` still ahead
    /// keep their fractions of the total, a drop already passed stays where it was.
    pub fn plan_steps(&mut self, step: usize, seconds_left: f64, seconds_per_step: f64) {
        let more = (0.95 * seconds_left.max(0.0) / seconds_per_step.max(1e-6)) as usize;
        self.move_end(step, (step + more).max(step + 1));
        self.plan_from_minutes = false;
    }

    /// Moves the end of a run that has taken `step` steps to `total` (which the caller keeps at
    /// `step` or beyond): the `lr_steps` still ahead keep their fractions of the run, a drop
    /// already passed stays where it was, so the steps taken keep the rates they were taken at.
    /// A drop at `step` itself is still ahead: it applies from the step of that index on
    /// (`train::learning_rate`), the next one to take. The weight average, which holds the
    /// checkpoint of its first step, has begun once `average_from` is `step`.
    pub fn move_end(&mut self, step: usize, total: usize) {
        let old = self.steps.max(1) as f64;
        let scaled = |s: usize| {
            (((s as f64 / old) * total as f64).round() as usize).clamp(step + 1, total.max(step + 1))
        };
        self.lr_steps.iter_mut().filter(|s| **s >= step).for_each(|s| *s = scaled(*s));
        if self.average_from > step {
            self.average_from = scaled(self.average_from);
        }
        self.steps = total;
    }

    /// Sets the run's length to `total` steps; `lr_steps` keep their fractions of it.
    pub fn set_steps(&mut self, total: usize) {
        let old = self.steps.max(1) as f64;
        let scaled = |s: usize| ((s as f64 / old) * total as f64).round() as usize;
        self.lr_steps = self.lr_steps.iter().map(|&s| scaled(s)).collect();
        if self.average_from > 0 {
            self.average_from = scaled(self.average_from).max(1);
        }
        self.steps = total;
    }
}

/// Where training samples come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "source", rename_all = "snake_case", deny_unknown_fields)]
#[allow(clippy::large_enum_variant)] // one per run, read once: its size does not matter
pub enum DataConfig {
    /// The synthetic stream: an endless sequence of fresh hands; validation and test use the
    /// fixed test stream.
    Synth {
        /// The distribution (the training distribution's base; see `protocol`).
        #[serde(default)]
        synth: SynthConfig,
        /// Cycle the first `repeat` samples of the stream (0: an endless stream of fresh hands).
        #[serde(default)]
        repeat: usize,
        /// How the held-out hands differ from the training hands (`standard`: not at all).
        #[serde(default)]
        protocol: Protocol,
    },
    /// A dataset in its distributed folder layout (see `handtree_data::dataset_root`):
    /// training on its protocol's training split, validation on its test split.
    Dataset {
        /// Which dataset's layout and protocol (`synth`: an NYU-layout folder `handtree synth`
        /// wrote).
        dataset: Dataset,
        /// The dataset's root folder.
        root: PathBuf,
        /// MSRA: the subject held out (0-8).
        #[serde(default)]
        test_subject: Option<usize>,
        /// The paper's redundancy removal on the training frames (mm, largest joint distance;
        /// the paper: 10; 0: off).
        #[serde(default = "default_dedup_mm")]
        dedup_mm: f64,
        /// A training frame that cannot be read when the run reaches it: `stop` (the default:
        /// exit 2, naming the frame) or `skip` (the next frame takes its place; the frames
        /// skipped are counted and named at the end). Left out of files when `stop`.
        #[serde(default, skip_serializing_if = "UnreadableFrames::is_stop")]
        unreadable: UnreadableFrames,
    },
}

fn default_dedup_mm() -> f64 {
    10.0
}

/// A whole run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// The preset and variant this was built from (informational).
    pub name: String,
    /// The network.
    pub model: ModelConfig,
    /// The loss.
    pub loss: LossConfig,
    /// Training.
    pub train: TrainConfig,
    /// Data.
    pub data: DataConfig,
    /// Augmentation of the training samples (validation samples are never augmented).
    #[serde(default)]
    pub augment: AugmentConfig,
    /// The centre network (stage 1) that gives test-time crops their centres.
    #[serde(default)]
    pub centre: CentreConfig,
}

/// A configuration that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// An unknown preset or variant name.
    #[error(transparent)]
    Unknown(#[from] handtree_core::UnknownName),
    /// The TOML could not be parsed.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// The values are inconsistent.
    #[error("invalid configuration: {0}")]
    Invalid(String),
}

fn node(name: &str, parent: &str, channels: &[i64], part: Option<&str>) -> TreeNode {
    TreeNode {
        name: name.into(),
        parent: parent.into(),
        channels: channels.to_vec(),
        part: part.map(Into::into),
    }
}

/// The paper's topology: root -> {index+middle, ring+pinky, thumb, palm};
/// index+middle -> {index, middle}; ring+pinky -> {ring, pinky}. `w` gives the channels of the
/// root blocks, the first-level blocks and the leaf blocks.
fn paper_tree(root: &[i64], level1: &[i64], leaf: &[i64]) -> Vec<TreeNode> {
    let mut t = vec![node("root", "", root, None)];
    t.push(node("index_middle", "root", level1, None));
    t.push(node("ring_pinky", "root", level1, None));
    // Thumb and palm take the first-level and leaf blocks in one node: every path has the same depth.
    let long: Vec<i64> = level1.iter().chain(leaf).copied().collect();
    t.push(node("thumb", "root", &long, Some("thumb")));
    t.push(node("palm", "root", &long, Some("palm")));
    for (f, p) in [
        ("index", "index_middle"),
        ("middle", "index_middle"),
        ("ring", "ring_pinky"),
        ("pinky", "ring_pinky"),
    ] {
        t.push(node(f, p, leaf, Some(f)));
    }
    t
}

/// The presets a run starts from. One list: [`Preset::ALL`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Preset {
    /// The paper's network: S = 192, FC 1024, its optimiser (a GPU job).
    Paper,
    /// Small enough to train in minutes on 2 cores: S = 96.
    Cpu,
    /// A minimal network for tests and smoke runs: seconds, one thread.
    Tiny,
}

impl Preset {
    /// Every preset.
    pub const ALL: [Preset; 3] = [Preset::Paper, Preset::Cpu, Preset::Tiny];

    /// The name on the command line and in a run's `name`.
    pub fn name(self) -> &'static str {
        match self {
            Preset::Paper => "paper",
            Preset::Cpu => "cpu",
            Preset::Tiny => "tiny",
        }
    }
}

/// The paper's ablation methods (section "Ablation study") and baselines, as variants of a
/// preset. One list: [`Variant::ALL`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Variant {
    /// The full model, 4:3+viewpoint+fusion.
    Full,
    /// 1:local: finger branches with their own joints only.
    M1Local,
    /// 2:1+palm: local poses include the palm joints.
    M2Palm,
    /// 3:2+constraint: L_app and L_dyn added.
    M3Constraint,
    /// 4:3+viewpoint+fusion (= full).
    M4Fusion,
    /// 5:4+aug: non-rigid augmentation, in-plane rotation +-30 deg.
    M5Aug,
    /// 6:4+aug: rotation +-90 deg.
    M6Aug,
    /// 7:6+palm: the final pose's palm joints from the viewpoint quaternion.
    M7Palm,
    /// Baseline: one chain of convs with the tree's conv parameters.
    SingleChannel,
    /// Baseline: one conv trunk, branches only in the FC layers.
    FcBranching,
}

impl Variant {
    /// Every variant.
    pub const ALL: [Variant; 10] = [
        Variant::Full,
        Variant::M1Local,
        Variant::M2Palm,
        Variant::M3Constraint,
        Variant::M4Fusion,
        Variant::M5Aug,
        Variant::M6Aug,
        Variant::M7Palm,
        Variant::SingleChannel,
        Variant::FcBranching,
    ];

    /// The name on the command line, in run names and folder names.
    pub fn name(self) -> &'static str {
        match self {
            Variant::Full => "full",
            Variant::M1Local => "m1_local",
            Variant::M2Palm => "m2_palm",
            Variant::M3Constraint => "m3_constraint",
            Variant::M4Fusion => "m4_fusion",
            Variant::M5Aug => "m5_aug",
            Variant::M6Aug => "m6_aug",
            Variant::M7Palm => "m7_palm",
            Variant::SingleChannel => "single_channel",
            Variant::FcBranching => "fc_branching",
        }
    }

    /// The label of the paper's ablation table.
    pub fn label(self) -> &'static str {
        match self {
            Variant::Full => "full",
            Variant::M1Local => "1:local",
            Variant::M2Palm => "2:1+palm",
            Variant::M3Constraint => "3:2+constraint",
            Variant::M4Fusion => "4:3+viewpoint+fusion",
            Variant::M5Aug => "5:4+aug (±30°)",
            Variant::M6Aug => "6:4+aug (±90°)",
            Variant::M7Palm => "7:6+palm",
            Variant::SingleChannel => "single-channel",
            Variant::FcBranching => "FC-branching",
        }
    }
}

impl std::fmt::Display for Preset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::fmt::Display for Variant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Preset {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<Self, ConfigError> {
        Ok(handtree_core::parse_named(s, &Preset::ALL, Preset::name, "preset")?)
    }
}

impl std::str::FromStr for Variant {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<Self, ConfigError> {
        Ok(handtree_core::parse_named(s, &Variant::ALL, Variant::name, "variant")?)
    }
}

impl RunConfig {
    /// A preset: `paper` (S = 192, FC 1024, the paper's optimiser) or `cpu` (small enough to
    /// train in minutes on 2 cores), with the full model (4:3+viewpoint+fusion).
    pub fn preset(preset: Preset) -> Self {
        let loss = LossConfig {
            local: 4.0,
            global: 4.0,
            appearance: 3.0,
            dynamics: 20.0,
            viewpoint: 4.0,
            dynamics_params: DynamicsParams::default(),
            constrain: Constrained::Fused,
        };
        let data =
            DataConfig::Synth { synth: SynthConfig::default(), repeat: 0, protocol: Protocol::Standard };
        // The pose network's crops are jittered only by the centre offsets within 60 mm: a crop
        // centred farther off has lost part of the hand (a fingertip lies 100-120 mm from the
        // palm centre, the cube's face 150 mm), and on the scenes, where one test-time centre in
        // seven or so is that far off, training on those crops cost 6-7 mm on every held-out set
        // at 1000 steps (docs/real.md, "Training crops that lost the hand"). Not `tiny` (below).
        let centre = CentreConfig { jitter_max_mm: 60.0, ..CentreConfig::default() };
        let paper = RunConfig {
            name: "paper/full".into(),
            model: ModelConfig {
                joints: JointLayout::Canonical21,
                architecture: Architecture::Tree,
                input_size: 192,
                cube_mm: 300.0,
                // 192 -> 96 -> 48 | 24 | 12 -> 6, then a 6x6 conv to the feature vector.
                tree: paper_tree(&[32, 64], &[64], &[96, 128]),
                feature: 1024,
                hidden: 1024,
                fusion_hidden: 1024,
                dropout: 0.3,
                local_palm: true,
                viewpoint: true,
                fusion: true,
                palm_from_viewpoint: false,
                palm_head: PalmHead::Paper,
                viewpoint_palm: ViewpointPalm::All,
                // Crops turned so the arm leaves them at the bottom: better at equal steps on
                // every held-out set and on the real frames (docs/real.md).
                roll: handtree_core::CropRoll::ArmDown,
                recentre: 0,
                turns_deg: Vec::new(),
            },
            loss,
            train: TrainConfig {
                seed: 1,
                batch: 50,
                steps: 12_000,
                // The paper's 0.5e-6 is for its unnormalised loss; ours is in half-cube units.
                lr: 1e-2,
                lr_steps: vec![9_000],
                lr_gamma: 0.1,
                momentum: 0.9,
                weight_decay: 0.0005,
                decay_biases: true,
                clip_grad_norm: 10.0,
                checkpoint_every: 1000,
                eval_every: 500,
                val_samples: 1000,
                workers: 4,
                threads: 0,
                minutes: 0.0,
                plan_from_minutes: false,
                precision: Precision::Auto,
                conv_layout: ConvLayout::Auto,
                init_from: None,
                average_from: 0,
            },
            data,
            augment: AugmentConfig::default(),
            centre,
        };
        match preset {
            Preset::Paper => paper,
            Preset::Cpu => {
                // The paper's network and optimiser at half its input size and a fraction of
                // its widths, on 2 cores.
                let mut c = paper;
                c.name = "cpu/full".into();
                let m = &mut c.model;
                // 96 -> 48 -> 24 | 12 | 6 -> 3, then a 3x3 conv to the feature vector.
                (m.input_size, m.tree, m.feature, m.hidden, m.fusion_hidden, m.dropout) =
                    (96, paper_tree(&[16, 32], &[32], &[48, 64]), 128, 256, 256, 0.2);
                let t = &mut c.train;
                // About 20 minutes on 2 cores at ~200 images/s.
                (t.batch, t.steps, t.lr_steps) = (32, 7_500, vec![5_600]);
                (t.checkpoint_every, t.eval_every, t.val_samples, t.workers, t.threads) =
                    (250, 250, 512, 1, 2);
                c
            }
            Preset::Tiny => {
                // A minimal network for tests and smoke runs: seconds, one thread, deterministic.
                let mut c = Self::preset(Preset::Cpu);
                c.name = "tiny/full".into();
                let m = &mut c.model;
                (m.input_size, m.tree, m.feature, m.hidden, m.fusion_hidden, m.dropout) =
                    (32, paper_tree(&[8], &[8], &[8]), 32, 32, 32, 0.0);
                let t = &mut c.train;
                (t.batch, t.steps, t.lr_steps, t.checkpoint_every, t.eval_every, t.val_samples, t.threads) =
                    (8, 200, vec![150], 20, 50, 16, 1);
                // Tests compare runs across machines: the same arithmetic everywhere.
                t.precision = Precision::Fp32;
                // Crops as seen: the tests of mirrored frames and engines compare predictions
                // to the pixel; the turn has tests of its own (upright.rs, tests/overfit.rs).
                c.model.roll = handtree_core::CropRoll::AsSeen;
                let k = &mut c.centre;
                (
                    k.input_size,
                    k.channels,
                    k.hidden,
                    k.steps,
                    k.batch,
                    k.train_frames,
                    k.calibration_frames,
                ) = (32, vec![8, 8], 32, 40, 16, 64, 32);
                c
            }
        }
    }

    /// Applies a variant: the paper's ablation methods (section "Ablation study") and baselines:
    /// 1:local, 2:1+palm, 3:2+constraint, 4:3+viewpoint+fusion (= full), 5:4+aug (non-rigid,
    /// rotation ±30), 6:4+aug (±90), 7:6+palm (palm joints from the quaternion), and the
    /// single-channel and FC-branching baselines.
    pub fn with_variant(mut self, variant: Variant) -> Result<Self, ConfigError> {
        let m = &mut self.model;
        let l = &mut self.loss;
        match variant {
            Variant::Full | Variant::M4Fusion => {}
            Variant::M1Local => {
                (m.local_palm, m.viewpoint, m.fusion) = (false, false, false);
                (l.global, l.appearance, l.dynamics, l.viewpoint) = (0.0, 0.0, 0.0, 0.0);
            }
            Variant::M2Palm => {
                (m.viewpoint, m.fusion) = (false, false);
                (l.global, l.appearance, l.dynamics, l.viewpoint) = (0.0, 0.0, 0.0, 0.0);
            }
            Variant::M3Constraint => {
                (m.viewpoint, m.fusion) = (false, false);
                (l.global, l.viewpoint) = (0.0, 0.0);
            }
            Variant::M5Aug => (self.augment.mode, self.augment.rotation_deg) = (AugmentMode::NonRigid, 30.0),
            Variant::M6Aug => (self.augment.mode, self.augment.rotation_deg) = (AugmentMode::NonRigid, 90.0),
            Variant::M7Palm => {
                m.palm_from_viewpoint = true;
                (self.augment.mode, self.augment.rotation_deg) = (AugmentMode::NonRigid, 90.0);
            }
            Variant::SingleChannel => {
                m.architecture = Architecture::SingleChannel;
                (m.viewpoint, m.fusion) = (false, true);
                (l.local, l.viewpoint) = (0.0, 0.0);
            }
            Variant::FcBranching => {
                m.architecture = Architecture::FcBranching;
                (m.viewpoint, m.fusion) = (false, false);
                (l.global, l.viewpoint) = (0.0, 0.0);
            }
        }
        let preset = self.name.split('/').next().unwrap_or("").to_string();
        self.name = format!("{preset}/{}", variant.name());
        self.validate()?;
        Ok(self)
    }

    /// Reads a configuration from TOML text; `path` names the file in errors.
    pub fn from_toml(text: &str, path: &str) -> Result<Self, ConfigError> {
        let c: RunConfig = toml::from_str(text)
            .map_err(|e| ConfigError::Parse { path: path.into(), message: e.to_string() })?;
        // A value out of range names the file it is in.
        c.validate().map_err(|e| ConfigError::Parse { path: path.into(), message: e.to_string() })?;
        Ok(c)
    }

    /// The configuration with `KEY=VALUE` overrides applied (`--set` of `handtree train` and
    /// `handtree ablation`): KEY is a dotted path into the TOML (`augment.palm_stretch`,
    /// `model.hidden`, `loss.constrain`), VALUE a TOML value (a bare word is a string). A key
    /// the configuration does not have, or a value of the wrong type, is an error naming it;
    /// the result is validated.
    pub fn with_overrides(self, sets: &[String]) -> Result<Self, ConfigError> {
        if sets.is_empty() {
            return Ok(self);
        }
        let c: RunConfig =
            handtree_data::overrides::with_overrides(&self, sets).map_err(ConfigError::Invalid)?;
        c.validate()?;
        Ok(c)
    }

    /// The configuration as TOML.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("a configuration always serialises")
    }

    /// Checks the values for consistency.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        let m = &self.model;
        let t = &self.train;
        if m.input_size < 16 || m.cube_mm <= 0.0 {
            return bad(format!("input_size {} / cube_mm {} out of range", m.input_size, m.cube_mm));
        }
        if t.batch == 0 || t.steps == 0 || t.lr.is_nan() || t.lr <= 0.0 {
            return bad("batch, steps and lr must be positive".into());
        }
        if t.average_from > t.steps {
            return bad(format!(
                "train.average_from {} lies beyond the run's {} steps: nothing would be averaged",
                t.average_from, t.steps
            ));
        }
        if !t.minutes.is_finite() || t.minutes < 0.0 {
            return bad(format!("minutes {} must be 0 (no limit) or positive", t.minutes));
        }
        if !(0.0..1.0).contains(&m.dropout) {
            return bad(format!("dropout {} must be in [0, 1)", m.dropout));
        }
        if m.recentre > MAX_RECENTRE {
            return bad(format!("model.recentre {} out of range: 0 to {MAX_RECENTRE}", m.recentre));
        }
        if let Err(e) = check_turns(&m.turns_deg) {
            return bad(format!("model.turns_deg: {e}"));
        }
        if m.palm_from_viewpoint && !m.viewpoint {
            return bad("palm_from_viewpoint needs viewpoint".into());
        }
        if m.viewpoint_joints().len() < 3 {
            return bad(format!(
                "viewpoint_palm {:?}: the {} layout leaves {} palm joints; a viewpoint needs 3",
                m.viewpoint_palm,
                m.joints,
                m.viewpoint_joints().len()
            ));
        }
        if !m.fusion && m.viewpoint && !m.local_palm {
            return bad(
                "without fusion the local poses must give the palm joints: viewpoint needs local_palm".into(),
            );
        }
        if m.architecture == Architecture::SingleChannel && !m.fusion {
            return bad("single_channel predicts the global pose: it needs fusion".into());
        }
        let l = &self.loss;
        if [l.local, l.global, l.appearance, l.dynamics, l.viewpoint].iter().any(|w| w.is_nan() || *w < 0.0) {
            return bad("loss weights must be non-negative".into());
        }
        self.centre.validate().map_err(ConfigError::Invalid)?;
        if let DataConfig::Synth { synth, .. } = &self.data {
            synth.validate().map_err(|e| ConfigError::Invalid(format!("data.synth: {e}")))?;
        }
        crate::tree_layout::TreeLayout::new(m).map(|_| ()).map_err(ConfigError::Invalid)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_and_variants_validate_and_round_trip_through_toml() {
        for p in Preset::ALL {
            for v in Variant::ALL {
                let c = RunConfig::preset(p).with_variant(v).unwrap();
                let back = RunConfig::from_toml(&c.to_toml(), "x.toml").unwrap();
                assert_eq!(back, c, "{p}/{v}");
                assert_eq!(c.name, format!("{}/{}", p.name(), v.name()));
                assert_eq!(p.name().parse::<Preset>().unwrap(), p);
                assert_eq!(v.name().parse::<Variant>().unwrap(), v);
            }
        }
        let e = "gpu".parse::<Preset>().unwrap_err().to_string();
        assert!(e.contains("paper, cpu, tiny"), "{e}");
        assert!("m9".parse::<Variant>().is_err());
    }

    /// 95 % of the remaining budget at the measured speed; the lr drops keep their fractions.
    #[test]
    fn a_budget_plan_fills_the_time_left_and_scales_the_lr_drops() {
        let mut t = RunConfig::preset(Preset::Cpu).train;
        (t.steps, t.lr_steps, t.plan_from_minutes) = (1000, vec![750], true);
        t.plan_steps(25, 200.0, 0.1);
        assert_eq!((t.steps, t.lr_steps.clone(), t.plan_from_minutes), (25 + 1900, vec![1444], false));
        // Revised at step 1500 (the drop passed) at half the speed: the drop stays.
        t.plan_steps(1500, 20.0, 0.2);
        assert_eq!((t.steps, t.lr_steps.clone()), (1500 + 95, vec![1444]));
        // Revised before the drop: it keeps its fraction of the new total.
        t.lr_steps = vec![1580];
        t.plan_steps(1550, 100.0, 0.2);
        assert_eq!((t.steps, t.lr_steps.clone()), (1550 + 475, vec![2006]));
        t.plan_steps(30, -5.0, 0.1);
        assert_eq!(t.steps, 31, "a spent budget still ends after the current step");
    }

    /// A drop at exactly the steps taken has not been applied yet (the step of that index is
    /// the next one), so a longer run moves it with the rest of the schedule; a drop among the
    /// steps taken stays.
    #[test]
    fn a_drop_at_the_steps_taken_moves_with_the_end() {
        let mut t = RunConfig::preset(Preset::Cpu).train;
        (t.steps, t.lr_steps) = (40_000, vec![20_000, 30_000]);
        t.move_end(30_000, 80_000);
        assert_eq!((t.steps, t.lr_steps.clone()), (80_000, vec![20_000, 60_000]));
        assert_eq!(t.average_from, 0, "no average stays no average");
        let mut t = RunConfig::preset(Preset::Cpu).train;
        (t.steps, t.lr_steps, t.average_from) = (100, vec![50], 50);
        t.move_end(50, 200);
        assert_eq!((t.lr_steps.clone(), t.average_from), (vec![100], 50), "the average began at 50");
    }

    #[test]
    fn overrides_set_dotted_keys_and_refuse_unknown_ones() {
        let c = RunConfig::preset(Preset::Cpu);
        let sets =
            ["loss.constrain=branches", "model.hidden = 64", "augment.rotation_deg=30", "train.minutes=0"]
                .map(String::from);
        let o = c.clone().with_overrides(&sets).unwrap();
        assert_eq!(o.loss.constrain, Constrained::Branches);
        assert_eq!((o.model.hidden, o.augment.rotation_deg, o.train.minutes), (64, 30.0, 0.0));
        assert_eq!(o.data, c.data, "the rest is untouched");
        for (set, says) in [
            ("loss.constrian=branches", "constrian"),
            ("augment.palm_scale.x=1", "not a table"),
            ("loss.constrain=everywhere", "--set"),
            ("model.hidden=\"wide\"", "--set"),
            ("model.dropout=1.5", "dropout"),
            ("hidden", "KEY=VALUE"),
            ("name.x=1", "not a table"),
        ] {
            let e = c.clone().with_overrides(&[set.to_string()]).unwrap_err().to_string();
            assert!(e.contains(says), "{set}: {e}");
        }
    }

    /// The presets cap the pose network's jitter at 60 mm and write it; a run's configuration
    /// from before the cap (no `jitter_max_mm`) reads as every offset, so it resumes as it began.
    #[test]
    fn presets_cap_the_jitter_and_older_runs_keep_every_offset() {
        for preset in Preset::ALL {
            let c = RunConfig::preset(preset);
            assert_eq!(c.centre.jitter_max_mm, 60.0);
            let text = c.to_toml();
            assert!(text.contains("jitter_max_mm = 60.0"), "{text}");
            let before: String =
                text.lines().filter(|l| !l.starts_with("jitter_max_mm")).map(|l| format!("{l}\n")).collect();
            assert_eq!(RunConfig::from_toml(&before, "old.toml").unwrap().centre.jitter_max_mm, 0.0);
        }
    }

    /// The presets score blob centres alone (`centre.score.ends` 0, left out of files) and do
    /// not search the scene; the realistic scenes' setting, two places within the blobs, and a
    /// scene search are written and read back.
    #[test]
    fn presets_score_blob_centres_and_the_places_within_them_are_a_setting() {
        for preset in Preset::ALL {
            let c = RunConfig::preset(preset);
            assert_eq!(c.centre.candidates(), handtree_core::Candidates::blobs(4));
            assert!(!c.to_toml().contains("ends = "), "left out when 0");
            let set = c.clone().with_overrides(&["centre.score.ends=2".into()]).unwrap();
            assert_eq!(set.centre.candidates(), handtree_core::Candidates { blobs: 4, ends: 2 });
            let text = set.to_toml();
            assert!(text.contains("ends = 2"), "{text}");
            assert_eq!(RunConfig::from_toml(&text, "run.toml").unwrap().centre.candidates().ends, 2);
            // The scene search is a setting too, left out of files when off.
            assert!(!text.contains("search_mm"), "left out when 0");
            let set = c.with_overrides(&["centre.score.search_mm=120".into()]).unwrap();
            let read = RunConfig::from_toml(&set.to_toml(), "run.toml").unwrap();
            assert_eq!(read.centre.score.map(|s| s.search_mm), Some(120.0));
        }
    }

    #[test]
    fn bad_toml_names_the_file() {
        let e = RunConfig::from_toml("name = 3", "run.toml").unwrap_err().to_string();
        assert!(e.starts_with("run.toml:"), "{e}");
        let mut c = RunConfig::preset(Preset::Cpu);
        c.model.dropout = 1.5;
        let e = RunConfig::from_toml(&c.to_toml(), "r.toml").unwrap_err().to_string();
        assert!(e.contains("dropout") && e.starts_with("r.toml: "), "{e}");
        let mut c = RunConfig::preset(Preset::Cpu);
        c.model.recentre = MAX_RECENTRE + 1;
        let e = RunConfig::from_toml(&c.to_toml(), "r.toml").unwrap_err().to_string();
        assert!(e.contains("model.recentre 9 out of range: 0 to 8"), "{e}");
        c.model.recentre = MAX_RECENTRE;
        assert!(RunConfig::from_toml(&c.to_toml(), "r.toml").is_ok());
        for (turns, needle) in [
            (vec![10.0, 0.0], "model.turns_deg: turn 0 degrees out of range"),
            (vec![-91.0], "turn -91 degrees out of range: each turn is non-zero and within ±90 degrees"),
            (vec![5.0; MAX_TURNS + 1], "9 turns given: at most 8"),
        ] {
            c.model.turns_deg = turns;
            let e = RunConfig::from_toml(&c.to_toml(), "r.toml").unwrap_err().to_string();
            assert!(e.contains(needle) && e.starts_with("r.toml: "), "{e}");
        }
        c.model.turns_deg = vec![-20.0, 20.0];
        let back = RunConfig::from_toml(&c.to_toml(), "r.toml").unwrap();
        assert_eq!(back.model.turns_deg, [-20.0, 20.0]);
        c.model.turns_deg.clear();
        assert!(!c.to_toml().contains("turns_deg"), "no turns leave the file as before the setting");
    }
}
