//! Samples as the network and the loss see them, in plain arrays (no tensors): the crop
//! (normalised), the appearance loss's depth gradients, the ground-truth joints relative to the
//! centre, the projection, the dynamics targets and the palm quaternion. Built on the data
//! workers, turned into tensors on the training thread.

use handtree_core::finger_dynamics::{DynamicsParams, FingerDynamics, hand_dynamics};
use handtree_core::{Crop, HandLayout, PalmTemplate, depth_slope, surface_normals};
use tch::{Device, Kind, Tensor};

/// Values of the projection per sample: centre M (mm), fx, fy, cx, cy, and the crop scales.
pub const PROJ: usize = 9;
/// Values of the dynamics targets per finger: state code, e_G (3), first-bend and second-bend flags.
pub const DYN: usize = 6;

/// A batch in plain arrays, sample-major.
#[derive(Debug, Clone, PartialEq)]
pub struct BatchData {
    /// Samples.
    pub size: usize,
    /// Crop side S.
    pub input_size: usize,
    /// Half the cube (mm): the unit of the network's inputs and outputs.
    pub half_cube: f32,
    /// Joints J per sample (the run's layout).
    pub joint_count: usize,
    /// `[B, S, S]` depth relative to the centre / half cube (cone background off the hand).
    pub input: Vec<f32>,
    /// `[B, 2, S, S]` dI/du and dI/dv (mm per crop pixel) from the crop's surface normals.
    pub grad: Vec<f32>,
    /// `[B, J, 3]` ground-truth joints minus the centre (mm).
    pub joints: Vec<f32>,
    /// `[B, PROJ]` projection (see [`PROJ`]).
    pub proj: Vec<f32>,
    /// `[B, 4, DYN]` dynamics targets of index, middle, ring, pinky (all "free", i.e. no
    /// loss, for layouts without four-joint fingers).
    pub dynamics: Vec<f32>,
    /// `[B, 4]` palm viewpoint quaternion (w, x, y, z).
    pub quaternion: Vec<f32>,
}

impl BatchData {
    /// An empty batch of `size` samples of side `input_size` with `joint_count` joints each.
    pub fn new(size: usize, input_size: usize, cube_mm: f64, joint_count: usize) -> Self {
        let s2 = input_size * input_size;
        Self {
            size,
            input_size,
            half_cube: (cube_mm / 2.0) as f32,
            joint_count,
            input: vec![0.0; size * s2],
            grad: vec![0.0; size * 2 * s2],
            joints: vec![0.0; size * joint_count * 3],
            proj: vec![0.0; size * PROJ],
            dynamics: vec![0.0; size * 4 * DYN],
            quaternion: vec![0.0; size * 4],
        }
    }

    /// The ground-truth joints of sample `b` relative to the centre (mm).
    pub fn sample_joints(&self, b: usize) -> &[f32] {
        let j = self.joint_count;
        &self.joints[b * j * 3..(b + 1) * j * 3]
    }
}

/// Writes the network input of `crop` into `out` (`S * S` values): its depth relative to the
/// centre divided by half its cube (mm / mm), cone background included. The one normalisation
/// of every network that reads crops (the pose network, the centre network).
pub fn network_input(crop: &Crop, out: &mut [f32]) {
    let half = (crop.transform().spec().cube_mm / 2.0) as f32;
    for (o, &d) in out.iter_mut().zip(crop.depth()) {
        *o = d / half;
    }
}

/// Per-worker scratch of [`write_sample`], so that filling a batch allocates nothing.
#[derive(Debug, Default)]
pub struct SampleScratch {
    normals: Vec<[f32; 3]>,
    turned: Vec<[f64; 3]>,
}

/// Writes one sample (a crop and its labels in `layout`, camera mm) into slot `b` of `batch`.
/// The targets (joints, dynamics, viewpoint) are the labels in the crop's turned camera
/// (`CropTransform::to_crop_camera`; the camera itself for a crop that is not rolled).
#[allow(clippy::too_many_arguments)]
pub fn write_sample(
    batch: &mut BatchData,
    b: usize,
    crop: &Crop,
    layout: &HandLayout,
    joints: &[[f64; 3]],
    dynamics: &DynamicsParams,
    (template, viewpoint): (&PalmTemplate, &[usize]),
    scratch: &mut SampleScratch,
) {
    let s = batch.input_size;
    assert_eq!(crop.size(), s, "crop size must match the batch");
    let s2 = s * s;
    network_input(crop, &mut batch.input[b * s2..(b + 1) * s2]);
    surface_normals(crop, &mut scratch.normals);
    let t = crop.transform();
    let bg_px = t.mm_per_pixel(0.0) as f32;
    let (gu, gv) = batch.grad[b * 2 * s2..(b + 1) * 2 * s2].split_at_mut(s2);
    for p in 0..s2 {
        let px = if crop.hand_mask()[p] { t.mm_per_pixel(crop.depth()[p] as f64) as f32 } else { bg_px };
        let [sx, sy] = depth_slope(scratch.normals[p]);
        gu[p] = sx * px;
        gv[p] = sy * px;
    }
    let m = t.centre();
    let n = batch.joint_count;
    assert_eq!(joints.len(), n, "labels must have the batch's joints");
    scratch.turned.clear();
    scratch.turned.extend(joints.iter().map(|&p| t.to_crop_camera(p)));
    let joints = &scratch.turned[..];
    for (j, p) in joints.iter().enumerate() {
        for k in 0..3 {
            batch.joints[(b * n + j) * 3 + k] = (p[k] - m[k]) as f32;
        }
    }
    let cam = t.camera();
    let [su, sv] = t.scale();
    let proj = [m[0], m[1], m[2], cam.fx, cam.fy, cam.cx, cam.cy, su, sv];
    for (o, v) in batch.proj[b * PROJ..(b + 1) * PROJ].iter_mut().zip(proj) {
        *o = v as f32;
    }
    let targets = match &layout.dynamics {
        Some(chains) => hand_dynamics(joints, chains, dynamics),
        None => [FingerDynamics::FREE; 4],
    };
    for (f, g) in targets.iter().enumerate() {
        let o = &mut batch.dynamics[(b * 4 + f) * DYN..(b * 4 + f + 1) * DYN];
        o[0] = g.state.code() as f32;
        o[1..4].copy_from_slice(&g.axis.map(|x| x as f32));
        o[4] = g.first_bend as u8 as f32;
        o[5] = g.second_bend as u8 as f32;
    }
    let mut palm = [[0.0; 3]; 8];
    assert!(viewpoint.len() <= palm.len(), "at most 8 viewpoint joints");
    for (o, &j) in palm.iter_mut().zip(viewpoint) {
        *o = joints[j];
    }
    let q = template.quaternion_to(&palm[..viewpoint.len()]);
    batch.quaternion[b * 4..(b + 1) * 4].copy_from_slice(&q.map(|x| x as f32));
}

/// A batch on the device.
#[derive(Debug)]
pub struct BatchTensors {
    /// `[B, 1, S, S]` network input.
    pub input: Tensor,
    /// `[B, S*S]` I in mm (input x half cube), the appearance loss's image.
    pub crop_mm: Tensor,
    /// `[B, 2, S*S]` dI/du, dI/dv (mm per crop pixel).
    pub grad: Tensor,
    /// `[B, J, 3]` ground truth relative to the centre (mm).
    pub joints: Tensor,
    /// `[B, PROJ]` projection.
    pub proj: Tensor,
    /// `[B, 4, DYN]` dynamics targets.
    pub dynamics: Tensor,
    /// `[B, 4]` palm quaternion.
    pub quaternion: Tensor,
    /// Crop side S.
    pub input_size: usize,
    /// Half the cube (mm).
    pub half_cube: f64,
}

impl BatchTensors {
    /// Moves a batch to `device` as tensors of `kind` (f32 for training, f64 for checks).
    pub fn new(b: &BatchData, device: Device, kind: Kind) -> Self {
        let (n, s) = (b.size as i64, b.input_size as i64);
        let t = |v: &[f32], shape: &[i64]| Tensor::from_slice(v).view(shape).to_kind(kind).to_device(device);
        let input = t(&b.input, &[n, 1, s, s]);
        Self {
            crop_mm: (&input * b.half_cube as f64).view([n, s * s]),
            input,
            grad: t(&b.grad, &[n, 2, s * s]),
            joints: t(&b.joints, &[n, b.joint_count as i64, 3]),
            proj: t(&b.proj, &[n, PROJ as i64]),
            dynamics: t(&b.dynamics, &[n, 4, DYN as i64]),
            quaternion: t(&b.quaternion, &[n, 4]),
            input_size: b.input_size,
            half_cube: b.half_cube as f64,
        }
    }
}
