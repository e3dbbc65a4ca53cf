//! The learned centre refinement (as DeepPrior++ and V2V-PoseNet refine their hand centres): a
//! small CNN that reads a coarse cube crop around the depth-only estimate
//! (`handtree_core::estimate_centre`) and regresses the offset from that estimate to the palm
//! centre (the centroid of the four palm joints, the centre the pose network's training crops
//! are cut around). It is trained first by `handtree train` (stage 1, a few hundred steps on
//! frames of the run's own training data) and then frozen; its measured error on frames it did
//! not train on is what the pose network's training crops are jittered by.
//!
//! Shapes: input `[B, 1, S_c, S_c]` (depth relative to the coarse centre / half the coarse cube;
//! cone background off the hand), output `[B, 3]` (offset / half the coarse cube, camera axes).

use std::path::Path;

use crate::batch::network_input;
use handtree_core::{CameraIntrinsics, Crop, CropSpec, CropTransform, DepthImage, Rng};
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
    /// Training steps (Adam).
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
        }
    }
}

impl CentreConfig {
    /// The coarse crop.
    pub fn crop_spec(&self) -> CropSpec {
        CropSpec { cube_mm: self.cube_mm, size: self.input_size }
    }

    /// Checks the values.
    pub fn validate(&self) -> Result<(), String> {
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

/// The network.
#[derive(Debug)]
pub struct CentreNet {
    vs: nn::VarStore,
    convs: Vec<nn::Conv2D>,
    fc: nn::Linear,
    out: nn::Linear,
    config: CentreConfig,
}

impl CentreNet {
    /// Fresh weights from libtorch's generator (seed it first for determinism).
    pub fn new(config: &CentreConfig, device: Device) -> Self {
        let vs = nn::VarStore::new(device);
        let root = vs.root() / "centre";
        let conv3 = nn::ConvConfig { padding: 1, ..Default::default() };
        let mut c = 1;
        let convs = config
            .channels
            .iter()
            .enumerate()
            .map(|(k, &o)| {
                let conv = nn::conv2d(&root / format!("conv{k}"), c, o, 3, conv3);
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
        let out = nn::linear(&root / "out", config.hidden, 3, zero);
        Self { vs, convs, fc, out, config: config.clone() }
    }

    /// The configuration.
    pub fn config(&self) -> &CentreConfig {
        &self.config
    }

    /// Offsets `[B, 3]` (half-cube units) for inputs `[B, 1, S_c, S_c]`.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let mut h = x.shallow_clone();
        for c in &self.convs {
            h = h.apply(c).relu().max_pool2d_default(2);
        }
        h.flatten(1, -1).apply(&self.fc).relu().apply(&self.out)
    }

    /// Refined centres (camera mm) of frames `depth[i]` from their coarse estimates.
    pub fn refine(&self, frames: &[(&DepthImage, [f64; 3])], camera: &CameraIntrinsics) -> Vec<[f64; 3]> {
        if frames.is_empty() {
            return Vec::new();
        }
        let spec = self.config.crop_spec();
        let half = spec.cube_mm / 2.0;
        let s = spec.size;
        let mut input = vec![0.0f32; frames.len() * s * s];
        let mut crop = handtree_data::Sample::blank(spec).crop;
        for (k, (depth, coarse)) in frames.iter().enumerate() {
            crop.fill(
                depth,
                CropTransform::new(*camera, *coarse, spec).expect("an estimated centre has depth"),
            );
            network_input(&crop, &mut input[k * s * s..(k + 1) * s * s]);
        }
        let x = Tensor::from_slice(&input).view([frames.len() as i64, 1, s as i64, s as i64]);
        let off = tch::no_grad(|| self.forward(&x.to_device(self.vs.device())))
            .to_device(Device::Cpu)
            .to_kind(Kind::Double);
        let off: Vec<f64> = Vec::try_from(off.flatten(0, -1)).expect("f64 offsets");
        frames
            .iter()
            .zip(off.chunks_exact(3))
            .map(|((_, c), o)| [c[0] + o[0] * half, c[1] + o[1] * half, c[2] + o[2] * half])
            .collect()
    }

    /// Trains on `set` (coarse crops and their target offsets) for the configured steps, batches
    /// drawn from `seed`. Returns the mean squared error (half-cube units) of the last 50 steps.
    pub fn train(&mut self, set: &CentreTrainingSet, seed: u64) -> Result<f64, tch::TchError> {
        let c = &self.config;
        let s = c.input_size as i64;
        let n = set.len();
        let mut opt = nn::Adam::default().build(&self.vs, c.lr)?;
        let mut rng = Rng::stream(seed ^ 0xCE47_0E7E, 0);
        let (mut window, mut count) = (0.0, 0usize);
        let s2 = (s * s) as usize;
        let mut x = vec![0.0f32; c.batch * s2];
        let mut y = vec![0.0f32; c.batch * 3];
        let device = self.vs.device();
        for step in 0..c.steps {
            // The learning rate drops tenfold for the last quarter.
            if step == c.steps * 3 / 4 {
                opt.set_lr(c.lr / 10.0);
            }
            for b in 0..c.batch {
                let i = (rng.next_u64() % n as u64) as usize;
                x[b * s2..(b + 1) * s2].copy_from_slice(&set.inputs[i * s2..(i + 1) * s2]);
                y[b * 3..b * 3 + 3].copy_from_slice(&set.targets[i]);
            }
            let xt = Tensor::from_slice(&x).view([c.batch as i64, 1, s, s]).to_device(device);
            let yt = Tensor::from_slice(&y).view([c.batch as i64, 3]).to_device(device);
            let loss =
                (self.forward(&xt) - yt).square().sum_dim_intlist(1, false, Kind::Float).mean(Kind::Float);
            opt.backward_step(&loss);
            if step + 50 >= c.steps {
                window += loss.double_value(&[]);
                count += 1;
            }
        }
        Ok(window / count.max(1) as f64)
    }

    /// Writes the weights (safetensors, atomically).
    pub fn save(&self, path: &Path) -> Result<(), tch::TchError> {
        let mut named: Vec<(String, Tensor)> = self.vs.variables().into_iter().collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        let tmp = path.with_extension(format!("tmp{}", std::process::id()));
        Tensor::write_safetensors(&named, &tmp)?;
        std::fs::rename(&tmp, path).map_err(tch::TchError::Io)
    }

    /// Reads weights written by [`CentreNet::save`] for `config`.
    pub fn load(config: &CentreConfig, path: &Path, device: Device) -> Result<Self, String> {
        let net = Self::new(config, device);
        let tensors: std::collections::HashMap<String, Tensor> = Tensor::read_safetensors(path)
            .map_err(|e| format!("{}: {e}", path.display()))?
            .into_iter()
            .collect();
        tch::no_grad(|| {
            for (name, mut p) in net.vs.variables() {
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
        let half = crop.transform().spec().cube_mm / 2.0;
        let s2 = crop.size() * crop.size();
        let start = self.inputs.len();
        self.inputs.resize(start + s2, 0.0);
        network_input(crop, &mut self.inputs[start..]);
        self.targets.push(std::array::from_fn(|k| ((palm[k] - coarse[k]) / half) as f32));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_config_validates_and_bad_sizes_are_named() {
        CentreConfig::default().validate().unwrap();
        let c = CentreConfig { input_size: 60, ..Default::default() };
        assert!(c.validate().unwrap_err().contains("centre.input_size 60"));
    }

    /// The net learns a constant offset from blank crops, and `refine` adds it in mm.
    #[test]
    fn learns_an_offset_and_refine_applies_it_in_mm() {
        tch::manual_seed(3);
        let config = CentreConfig {
            input_size: 16,
            channels: vec![4],
            hidden: 8,
            steps: 300,
            batch: 8,
            lr: 1e-2,
            ..Default::default()
        };
        let mut net = CentreNet::new(&config, Device::Cpu);
        let img = DepthImage::from_mm(64, 48, vec![500.0; 64 * 48]);
        let cam = CameraIntrinsics::MSRA;
        let coarse = [0.0, 0.0, 520.0];
        let crop = Crop::new(&img, CropTransform::new(cam, coarse, config.crop_spec()).unwrap());
        let mut set = CentreTrainingSet::default();
        for _ in 0..4 {
            set.push(&crop, coarse, [20.0, -10.0, 540.0]);
        }
        let mse = net.train(&set, 1).unwrap();
        assert!(mse < 1e-4, "{mse}");
        let r = net.refine(&[(&img, coarse)], &cam)[0];
        assert!(
            (r[0] - 20.0).abs() < 2.0 && (r[1] + 10.0).abs() < 2.0 && (r[2] - 540.0).abs() < 2.0,
            "{r:?}"
        );
    }
}
