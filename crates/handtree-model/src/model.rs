//! A run's trained model: the pose network with its palm template, and the centre network that
//! finds the crops it reads. Loaded from a run folder, it predicts joints in camera mm; scoring
//! them is handtree-eval's job.

use std::collections::HashMap;
use std::path::Path;

use handtree_core::{Crop, CropTransform, JointLayout, PalmTemplate};
use handtree_data::CentreStrategy;
use handtree_eval::JointErrors;
use tch::{Device, Kind, Tensor, nn};

use crate::batch::{BatchData, BatchTensors};
use crate::centre_net::{CentreInt8, CentreNet};
use crate::config::RunConfig;
use crate::error::{TrainError, run_err};
use crate::held_out::HeldOut;
use crate::localiser::Localiser;
use crate::loss::{LossValues, final_pose, loss};
use crate::network::{Heads, Outputs, TreeNet};
use crate::onnx_engine::OrtNet;
use crate::precision::Precision;
use crate::run_dir::{RunDir, write_tensors_atomic};
use crate::sources::RunFrames;

/// The per-run seed of libtorch's generator for a purpose (`step` = a training step, or a
/// reserved value for initialisation).
pub(crate) fn step_seed(seed: u64, step: usize) -> i64 {
    let mut r = handtree_core::Rng::stream(seed ^ 0xD80F_0D80, step as u64);
    (r.next_u64() >> 1) as i64
}

/// Scores of a model on a held-out set.
#[derive(Debug, Clone)]
pub struct Scores {
    /// Mean 3D error (mm).
    pub mean_mm: f64,
    /// Loss terms averaged over the set.
    pub loss: LossValues,
    /// Per frame and joint, the 3D error (mm), computed by handtree-eval.
    pub errors: JointErrors,
    /// Per frame, the predicted joints in the run's layout (camera mm).
    pub predicted: Vec<Vec<[f64; 3]>>,
}

impl Scores {
    /// Scores of `predicted` against `truth` (per frame, camera mm, `joints` joints each), the
    /// errors computed by handtree-eval; `loss` as measured where the predictions were made.
    pub fn of(
        joints: usize,
        truth: &[Vec<[f64; 3]>],
        predicted: Vec<Vec<[f64; 3]>>,
        loss: LossValues,
    ) -> Self {
        let flat = |v: &[Vec<[f64; 3]>]| v.iter().flatten().copied().collect::<Vec<[f64; 3]>>();
        let errors = JointErrors::between(joints, &flat(truth), &flat(&predicted));
        Scores { mean_mm: errors.mean(), loss, errors, predicted }
    }
}

/// The model of a run, with everything needed to save and restore it.
pub struct Model {
    /// Parameters of the pose network.
    pub vs: nn::VarStore,
    /// The pose network.
    pub net: TreeNet,
    /// The configuration.
    pub config: RunConfig,
    /// The palm template (mm) and its normalised tensor `[P, 3]` (P palm joints).
    pub template: PalmTemplate,
    template_tensor: Tensor,
    /// The centre network, where the run has one.
    pub centre: Option<CentreNet>,
    /// The pose network in ONNX Runtime, where inference runs there ([`Model::use_engine`]).
    ort: Option<OrtNet>,
    /// The engine inference runs on (`Libtorch`, `OnnxRuntime` or `OnnxRuntimeInt8`).
    engine: Engine,
}

/// Training crops the int8 engine's activation ranges are calibrated on.
pub const INT8_CALIBRATION_CROPS: usize = 256;

/// Where a loaded model's pose network runs. One list: [`Engine::ALL`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Engine {
    /// ONNX Runtime where it is installed and the device is the CPU, else libtorch (said once
    /// on stderr).
    Auto,
    /// ONNX Runtime's CPU provider (an error where it is missing).
    OnnxRuntime,
    /// ONNX Runtime with the network quantised to int8 (static: uint8 activations calibrated
    /// on the run's own training crops, int8 per-channel weights), stored in the run folder as
    /// `model_int8.onnx` the first time; the centre network's passes too where its configuration
    /// says `centre.int8` (calibrated on the crops they read at test time, `centre_int8.onnx`,
    /// `centre_fine_int8.onnx`).
    OnnxRuntimeInt8,
    /// libtorch (tch), on any device.
    Libtorch,
}

impl Engine {
    /// Every engine.
    pub const ALL: [Engine; 4] =
        [Engine::Auto, Engine::OnnxRuntime, Engine::OnnxRuntimeInt8, Engine::Libtorch];

    /// The fastest engine installed for one frame at a time on the CPU: int8 in ONNX Runtime
    /// (as accurate as fp32 within 0.01 mm on the runs measured, docs/training.md) where it is
    /// installed, else libtorch.
    pub fn fastest() -> Self {
        if crate::onnx_engine::available().is_ok() { Engine::OnnxRuntimeInt8 } else { Engine::Libtorch }
    }

    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Engine::Auto => "auto",
            Engine::OnnxRuntime => "onnxruntime",
            Engine::OnnxRuntimeInt8 => "onnxruntime-int8",
            Engine::Libtorch => "libtorch",
        }
    }
}

impl std::str::FromStr for Engine {
    type Err = handtree_core::UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        handtree_core::parse_named(s, &Engine::ALL, Engine::name, "inference engine")
    }
}

impl Model {
    /// A freshly initialised pose network (weights from the seed), without a centre network.
    pub fn new(config: &RunConfig, template: PalmTemplate, device: Device) -> Result<Self, TrainError> {
        tch::manual_seed(step_seed(config.train.seed, usize::MAX) ^ 0x5EED);
        let vs = nn::VarStore::new(device);
        let net = TreeNet::new(&vs.root(), &config.model).map_err(TrainError::Run)?;
        let half = config.model.cube_mm / 2.0;
        let flat: Vec<f64> = template.points.iter().flat_map(|p| p.map(|x| x / half)).collect();
        let viewpoint = config.model.viewpoint_joints();
        if template.points.len() != viewpoint.len() {
            return Err(TrainError::Run(format!(
                "the palm template has {} joints, the {} layout's viewpoint ({:?}) {}",
                template.points.len(),
                config.model.joints,
                config.model.viewpoint_palm,
                viewpoint.len()
            )));
        }
        let template_tensor = Tensor::from_slice(&flat).view([-1, 3]).to_kind(Kind::Float).to_device(device);
        Ok(Self {
            vs,
            net,
            config: config.clone(),
            template,
            template_tensor,
            centre: None,
            ort: None,
            engine: Engine::Libtorch,
        })
    }

    /// Loads a trained run: its config, template, final (or last-checkpoint) weights and its
    /// centre network. A run folder from before the centre network loads with depth-only,
    /// unrefined centres, said once on stderr.
    pub fn load(run: &RunDir, device: Device) -> Result<Self, TrainError> {
        let text = std::fs::read_to_string(run.config()).map_err(|e| run_err(&run.config(), e))?;
        let config = RunConfig::from_toml(&text, &run.config().display().to_string())
            .map_err(|e| TrainError::Run(e.to_string()))?;
        let template = read_template(&run.template())?;
        let mut model = Self::new(&config, template, device)?;
        model.copy_in_run(run)?;
        model.centre = load_centre_net(run, &config, device)?;
        Ok(model)
    }

    /// Copies in the pose network weights of the run in `run`: its final weights, or those of
    /// its last checkpoint where it has not finished. A missing tensor or one of another shape
    /// (another architecture or joint layout) is refused, naming it and the file.
    pub fn copy_in_run(&self, run: &RunDir) -> Result<(), TrainError> {
        let (weights, prefix) =
            if run.model().is_file() { (run.model(), "") } else { (run.checkpoint(), "model.") };
        let tensors: HashMap<String, Tensor> =
            Tensor::read_safetensors(&weights).map_err(|e| run_err(&weights, e))?.into_iter().collect();
        self.copy_in(&tensors, prefix, &weights)
    }

    /// The parameters by name, sorted.
    pub fn named_params(&self) -> Vec<(String, Tensor)> {
        let mut v: Vec<(String, Tensor)> = self.vs.variables().into_iter().collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }

    /// Copies `tensors` (named `prefix` + parameter name) into the parameters.
    pub fn copy_in(
        &self,
        tensors: &HashMap<String, Tensor>,
        prefix: &str,
        path: &Path,
    ) -> Result<(), TrainError> {
        tch::no_grad(|| {
            for (name, mut p) in self.named_params() {
                let t = tensors
                    .get(&format!("{prefix}{name}"))
                    .ok_or_else(|| run_err(path, format!("no tensor {prefix}{name}")))?;
                if t.size() != p.size() {
                    return Err(run_err(
                        path,
                        format!("{name}: shape {:?}, the model has {:?}", t.size(), p.size()),
                    ));
                }
                p.copy_(t);
            }
            Ok(())
        })
    }

    /// The test-time centres of this run: depth-only, refined by its centre network.
    pub fn localiser(&self) -> Localiser<'_> {
        Localiser::depth(self.centre.as_ref())
    }

    /// The centres `strategy` names for this run: its own test-time centres (`depth`), the
    /// `given` centres of a file (`file`), or the labels' (`ground-truth`, a diagnostic).
    pub fn localiser_for(
        &self,
        strategy: CentreStrategy,
        given: Option<Vec<Option<[f64; 3]>>>,
    ) -> Result<Localiser<'_>, TrainError> {
        Ok(match strategy {
            CentreStrategy::Depth => self.localiser(),
            CentreStrategy::File => Localiser::file(
                given.ok_or_else(|| TrainError::Run("centres from a file need the file's centres".into()))?,
            ),
            CentreStrategy::GroundTruth => Localiser::ground_truth(self.config.model.joints),
        })
    }

    /// Runs the pose network's inference on `engine` (a new model runs on libtorch), and the
    /// centre network's on ONNX Runtime with an ONNX engine (fp32, or int8 with the int8
    /// engine); `run` is the model's folder, where the int8 engine keeps its quantised graphs.
    /// Returns the engine used.
    pub fn use_engine(&mut self, engine: Engine, run: &RunDir) -> Result<Engine, TrainError> {
        let on_cpu = self.vs.device() == Device::Cpu;
        let threads = usize::try_from(tch::get_num_threads()).unwrap_or(1);
        let size = self.config.model.input_size as i64;
        let (ort, used) = match engine {
            Engine::Libtorch => (None, Engine::Libtorch),
            Engine::OnnxRuntime | Engine::OnnxRuntimeInt8 if !on_cpu => {
                return Err(TrainError::Run(format!(
                    "the {} engine runs on the CPU only: use --device cpu",
                    engine.name()
                )));
            }
            Engine::OnnxRuntimeInt8 => {
                let bytes = self.int8_graph(run)?;
                let net =
                    OrtNet::from_bytes(&bytes, size, threads).map_err(|e| run_err(&run.model_int8(), e))?;
                (Some(net), Engine::OnnxRuntimeInt8)
            }
            Engine::OnnxRuntime => {
                let net = OrtNet::new(&self.net, threads).map_err(|e| TrainError::Run(e.to_string()))?;
                (Some(net), Engine::OnnxRuntime)
            }
            Engine::Auto if !on_cpu => (None, Engine::Libtorch),
            Engine::Auto => match OrtNet::new(&self.net, threads) {
                Ok(net) => (Some(net), Engine::OnnxRuntime),
                Err(e) => {
                    static SAID: std::sync::Once = std::sync::Once::new();
                    SAID.call_once(|| eprintln!("note: inference runs on libtorch: {e}"));
                    (None, Engine::Libtorch)
                }
            },
        };
        // The centre network follows the pose network onto ONNX Runtime, in int8 only where its
        // configuration asks for it (`centre.int8`), so that an ONNX engine's inference runs no
        // libtorch thread pool.
        let centre_int8 = match (&self.centre, used) {
            (Some(centre), Engine::OnnxRuntimeInt8) if self.config.centre.int8 => {
                Some(self.centre_int8(centre, run)?)
            }
            _ => None,
        };
        if let Some(centre) = &mut self.centre {
            match used {
                Engine::OnnxRuntime | Engine::OnnxRuntimeInt8 => {
                    let int8 = centre_int8.is_some();
                    centre.use_onnx_runtime(threads, centre_int8).map_err(|e| match int8 {
                        false => run_err(&run.centre_net(), e),
                        true => TrainError::Run(format!(
                            "{e} ({} or {}: delete them to quantise the centre network again)",
                            run.centre_int8().display(),
                            run.centre_fine_int8().display()
                        )),
                    })?
                }
                _ => centre.use_libtorch(),
            }
        }
        (self.ort, self.engine) = (ort, used);
        Ok(used)
    }

    /// The int8 graph of this run: `model_int8.onnx` of its folder where it is newer than the
    /// weights, else quantised now (calibrated on [`INT8_CALIBRATION_CROPS`] of the run's
    /// training crops, centred on their labels as in training, unaugmented) and written there.
    fn int8_graph(&self, run: &RunDir) -> Result<Vec<u8>, TrainError> {
        let path = run.model_int8();
        let weights = if run.model().is_file() { run.model() } else { run.checkpoint() };
        if made_after(&path, &weights) {
            return std::fs::read(&path).map_err(|e| run_err(&path, e));
        }
        let crops = crate::held_out::training_samples(self, INT8_CALIBRATION_CROPS)
            .map_err(|e| TrainError::Run(format!("int8 calibration needs the run's training frames: {e}")))?;
        let input: Vec<f32> = crops.batches.iter().flat_map(|b| b.input.iter().copied()).collect();
        let bytes =
            crate::onnx_engine::quantise(&self.net, &input).map_err(|e| TrainError::Run(e.to_string()))?;
        handtree_core::write_atomic(&path, &bytes).map_err(|e| run_err(&path, e))?;
        eprintln!("int8: calibrated on {} training crops, wrote {}", crops.len(), path.display());
        Ok(bytes)
    }

    /// The int8 graphs of this run's centre network: `centre_int8.onnx` (and, with a fine pass,
    /// `centre_fine_int8.onnx`) of its folder where they are newer than its weights, else
    /// quantised now (calibrated on stage 1's calibration frames,
    /// `centre_training::quantise_centre_net`) and written there.
    fn centre_int8(&self, centre: &CentreNet, run: &RunDir) -> Result<CentreInt8, TrainError> {
        let fresh = |p: &Path| made_after(p, &run.centre_net());
        let (coarse, fine) = (run.centre_int8(), run.centre_fine_int8());
        let has_fine = self.config.centre.fine.is_some();
        if fresh(&coarse) && (!has_fine || fresh(&fine)) {
            let read = |p: &Path| std::fs::read(p).map_err(|e| run_err(p, e));
            return Ok(CentreInt8 {
                coarse: read(&coarse)?,
                fine: has_fine.then(|| read(&fine)).transpose()?,
            });
        }
        let frames = RunFrames::open(&self.config)?;
        let int8 = crate::centre_training::quantise_centre_net(centre, &*frames.train, &self.config.centre)?;
        handtree_core::write_atomic(&coarse, &int8.coarse).map_err(|e| run_err(&coarse, e))?;
        if let Some(bytes) = &int8.fine {
            handtree_core::write_atomic(&fine, bytes).map_err(|e| run_err(&fine, e))?;
        }
        eprintln!("int8: calibrated the centre network, wrote {}", coarse.display());
        Ok(int8)
    }

    /// The engine inference runs on.
    pub fn engine(&self) -> Engine {
        self.engine
    }

    /// The network's outputs (evaluation mode, fp32) for `n` crops of network input `input`
    /// (`[n, 1, S, S]` row-major): `heads` [`Heads::Pose`] on this model's engine and device,
    /// [`Heads::All`] on libtorch.
    fn infer(&self, input: &[f32], n: usize, heads: Heads) -> Outputs {
        if let (Some(ort), Heads::Pose) = (&self.ort, heads) {
            match ort.run(input, n) {
                Ok(out) => return out,
                Err(e) => {
                    static SAID: std::sync::Once = std::sync::Once::new();
                    SAID.call_once(|| eprintln!("warning: {e}; inference continues on libtorch"));
                }
            }
        }
        let s = self.config.model.input_size as i64;
        let x = Tensor::from_slice(input).view([n as i64, 1, s, s]).to_device(self.vs.device());
        match heads {
            Heads::All => self.net.forward_with(&x, false, Precision::Fp32),
            Heads::Pose => self.net.forward_pose(&x),
        }
    }

    /// Predicted poses `[B, J, 3]` (mm relative to the centre) and the loss, without gradients.
    /// On libtorch every head runs and the loss is computed (training's validation); on ONNX
    /// Runtime the inference graph runs, which lacks the heads the loss needs: its terms are NaN.
    pub fn evaluate(&self, data: &BatchData, batch: &BatchTensors) -> (Tensor, LossValues) {
        tch::no_grad(|| {
            let heads = if self.ort.is_some() { Heads::Pose } else { Heads::All };
            let out = self.infer(&data.input, data.size, heads);
            let values = match heads {
                Heads::All => loss(&out, batch, &self.config.model, &self.config.loss).values(),
                Heads::Pose => LossValues::not_computed(),
            };
            (final_pose(&out, &self.config.model, &self.template_tensor) * batch.half_cube, values)
        })
    }

    /// Joints the model predicts (its layout's).
    pub fn joint_count(&self) -> usize {
        self.config.model.joints.len()
    }

    /// The layout a prediction is written in for a dataset evaluated in `wanted`: `wanted`
    /// where the run's joints include it (NYU 14 of NYU 36, say), else the run's own; and for
    /// each of its joints, the index among the run's.
    pub fn output_layout(&self, wanted: JointLayout) -> (JointLayout, Vec<usize>) {
        let own = self.config.model.joints;
        match wanted.selection_from(own) {
            Some(selection) => (wanted, selection),
            None => (own, (0..own.len()).collect()),
        }
    }

    /// Predicted joints (camera mm, the run's layout) of each crop, in one batch.
    pub fn predict_crops(&self, crops: &[&Crop]) -> Vec<Vec<[f64; 3]>> {
        if crops.is_empty() {
            return Vec::new();
        }
        let spec = self.config.model.crop_spec();
        let s = spec.size;
        let mut input = vec![0.0f32; crops.len() * s * s];
        for (k, c) in crops.iter().enumerate() {
            assert_eq!(c.transform().spec(), spec, "crops must be cut as the model's");
            crate::batch::network_input(c, &mut input[k * s * s..(k + 1) * s * s]);
        }
        let pose = tch::no_grad(|| {
            let out = self.infer(&input, crops.len(), Heads::Pose);
            final_pose(&out, &self.config.model, &self.template_tensor) * (spec.cube_mm / 2.0)
        });
        let flat: Vec<f64> = Vec::try_from(pose.to_device(Device::Cpu).to_kind(Kind::Double).flatten(0, -1))
            .expect("f64 poses");
        crops
            .iter()
            .zip(flat.chunks_exact(3 * self.joint_count()))
            .map(|(c, p)| camera_joints(p, c.transform()))
            .collect()
    }

    /// Scores the model on a held-out set: predictions in camera mm against the labels, the
    /// errors computed by handtree-eval.
    pub fn score(&self, set: &HeldOut) -> Scores {
        let device = self.vs.device();
        let (mut predicted, mut sum, mut n) = (Vec::with_capacity(set.len()), LossValues::default(), 0usize);
        for b in &set.batches {
            let bt = BatchTensors::new(b, device, Kind::Float);
            let (pose, l) = self.evaluate(b, &bt);
            let pose: Vec<f64> =
                Vec::try_from(pose.to_device(Device::Cpu).to_kind(Kind::Double).flatten(0, -1))
                    .expect("f64 poses");
            for p in pose.chunks_exact(3 * self.joint_count()) {
                predicted.push(camera_joints(p, &set.transforms[predicted.len()]));
            }
            sum.add_scaled(&l, b.size as f64);
            n += b.size;
        }
        Scores::of(self.joint_count(), &set.truth, predicted, sum.divided(n.max(1) as f64))
    }

    /// Writes the weights alone (PyTorch names), atomically.
    pub fn save_weights(&self, path: &Path) -> Result<(), TrainError> {
        write_tensors_atomic(path, &self.named_params())
    }
}

/// Joints in camera mm from a network pose `p` (x y z per joint, mm relative to the centre of
/// the crop `t`, in its turned camera).
fn camera_joints(p: &[f64], t: &CropTransform) -> Vec<[f64; 3]> {
    let m = t.centre();
    p.chunks_exact(3).map(|q| t.from_crop_camera([q[0] + m[0], q[1] + m[1], q[2] + m[2]])).collect()
}

/// Whether `derived` (a graph quantised from weights) exists and was written no earlier than
/// `weights`, so that it still matches them.
fn made_after(derived: &Path, weights: &Path) -> bool {
    let modified = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
    matches!((modified(derived), modified(weights)), (Some(d), Some(w)) if d >= w)
}

/// The centre network of a run, if its configuration asks for one and it was trained.
fn load_centre_net(
    run: &RunDir,
    config: &RunConfig,
    device: Device,
) -> Result<Option<CentreNet>, TrainError> {
    if !config.centre.refine {
        return Ok(None);
    }
    let path = run.centre_net();
    if !path.is_file() {
        eprintln!(
            "note: {} has no centre network (a run from before centre refinement): its test-time centres are \
             the depth-only estimate, unrefined, and its pose network was trained on ground-truth-centred \
             crops; retrain it (handtree train) for the user-path accuracy",
            run.dir.display()
        );
        return Ok(None);
    }
    CentreNet::load(&config.centre, &path, device).map(Some).map_err(TrainError::Run)
}

/// Reads a palm template written by training.
pub fn read_template(path: &Path) -> Result<PalmTemplate, TrainError> {
    let text = std::fs::read_to_string(path).map_err(|e| run_err(path, e))?;
    serde_json::from_str(&text).map_err(|e| run_err(path, e))
}
