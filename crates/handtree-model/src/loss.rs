//! The constrained loss of the paper (eq. 1): L = l1 L_loc + l2 L_glo + l3 L_app + l4 L_dyn,
//! per sample, averaged over the batch, with the terms in the paper's units: squared errors in
//! mm^2, L_app in mm, L_dyn in cosines (weights 4, 4, 3, 20).
//!
//! The objective minimised is that loss divided by (c/2)^2 (c the cube edge), plus the viewpoint
//! quaternion's squared error weighted on that scale. The division is only a change of unit
//! (positions in half cubes, the network's own unit) that lets a learning rate near 1e-2 work;
//! the balance of the terms stays the paper's. (Giving the paper's weights to terms all measured
//! in half cubes instead makes L_app and L_dyn dominate: 32 mm instead of 14 mm after the same
//! 1200 steps of the cpu preset, measured.)
//!
//! L_app's gradient is the paper's (section 3.3), not autodiff through a pixel lookup: for every
//! joint whose depth lies in front of the surface, the objective adds the surrogate
//! `sg(dI/du) u(j) + sg(dI/dv) v(j) - z(j)` (dI/du, dI/dv from the crop's surface normals, u, v the
//! joint's crop projection), whose gradient is the chain rule of eqs. 7-10; the true hinge value
//! is reported separately. Outside the crop the cone background is smooth and differentiated as is.
//!
//! Which pose the constraints act on is `loss.constrain` ([`Constrained`]): the fused pose (the
//! default), or, as the paper's section 3.2 reads, every local branch's own joints.

use handtree_core::finger_dynamics::DynamicsParams;
use tch::{Kind, Tensor};

use crate::batch::BatchTensors;
use crate::config::{Constrained, LossConfig, ModelConfig};
use crate::network::{Outputs, PARTS};

/// Every term's value, averaged over the batch (the objective uses L_app's surrogate instead).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct LossValues {
    /// The objective's value: the weighted terms / (c/2)^2 plus the weighted viewpoint error.
    pub total: f64,
    /// L_loc (mm^2).
    pub local: f64,
    /// L_glo (mm^2).
    pub global: f64,
    /// L_app, the true hinge (mm).
    pub appearance: f64,
    /// L_dyn.
    pub dynamics: f64,
    /// Viewpoint quaternion error.
    pub viewpoint: f64,
}

impl LossValues {
    /// Every term NaN: a loss that was not computed (an inference graph without the heads).
    pub fn not_computed() -> Self {
        Self {
            total: f64::NAN,
            local: f64::NAN,
            global: f64::NAN,
            appearance: f64::NAN,
            dynamics: f64::NAN,
            viewpoint: f64::NAN,
        }
    }

    /// The terms with their names, for messages and logs.
    pub fn named(&self) -> [(&'static str, f64); 6] {
        [
            ("total", self.total),
            ("L_loc", self.local),
            ("L_glo", self.global),
            ("L_app", self.appearance),
            ("L_dyn", self.dynamics),
            ("L_view", self.viewpoint),
        ]
    }

    /// The terms in the order of [`named`](LossValues::named), to write in place.
    pub(crate) fn fields_mut(&mut self) -> [&mut f64; 6] {
        [
            &mut self.total,
            &mut self.local,
            &mut self.global,
            &mut self.appearance,
            &mut self.dynamics,
            &mut self.viewpoint,
        ]
    }

    /// Adds `w` times `other` to every term (a weighted running sum over batches).
    pub fn add_scaled(&mut self, other: &LossValues, w: f64) {
        let mut other = *other;
        for (acc, v) in self.fields_mut().into_iter().zip(other.fields_mut()) {
            *acc += *v * w;
        }
    }

    /// Every term divided by `k` (a running sum made a mean).
    pub fn divided(mut self, k: f64) -> Self {
        for v in self.fields_mut() {
            *v /= k;
        }
        self
    }
}

/// The loss of one forward pass: the objective to back-propagate and the scalar terms.
#[derive(Debug)]
pub struct Loss {
    /// The objective (mean over the batch).
    pub objective: Tensor,
    terms: [Option<Tensor>; 5],
    /// Each term's factor in the objective (its weight, divided by (c/2)^2 but for the viewpoint).
    weights: [f64; 5],
}

impl Loss {
    /// The terms as numbers (synchronises with the device).
    pub fn values(&self) -> LossValues {
        let v = |t: &Option<Tensor>| t.as_ref().map_or(0.0, |t| t.double_value(&[]));
        let [local, global, appearance, dynamics, viewpoint] = [0, 1, 2, 3, 4].map(|i| v(&self.terms[i]));
        let w = self.weights;
        let total = w[0] * local + w[1] * global + w[2] * appearance + w[3] * dynamics + w[4] * viewpoint;
        LossValues { total, local, global, appearance, dynamics, viewpoint }
    }
}

/// Indices tensor of joints.
fn index(joints: &[usize], device: tch::Device) -> Tensor {
    Tensor::from_slice(&joints.iter().map(|&j| j as i64).collect::<Vec<_>>()).to_device(device)
}

/// The pose the local heads give: each joint the mean of every local-pose output of it (a
/// finger root that is also a palm joint is output twice by its finger's head, and counts twice).
/// `[B, J, 3]`, normalised units. `None` if the model has no local heads.
pub fn assemble_local(out: &Outputs, model: &ModelConfig) -> Option<Tensor> {
    let first = out.local.iter().flatten().next()?;
    let (b, device, kind) = (first.size()[0], first.device(), first.kind());
    let layout = model.joints.hand();
    let mut sum = Tensor::zeros([b, layout.len() as i64, 3], (kind, device));
    let mut count = vec![0.0f64; layout.len()];
    for (slot, local) in out.local.iter().enumerate() {
        let Some(local) = local else { continue };
        let joints = PARTS[slot].local_joints(layout, model.local_palm);
        joints.iter().for_each(|&j| count[j] += 1.0);
        sum = sum.index_add(1, &index(&joints, device), &local.view([b, joints.len() as i64, 3]));
    }
    let inverse: Vec<f64> = count.iter().map(|c| 1.0 / c.max(1.0)).collect();
    let count = Tensor::from_slice(&inverse).to_kind(kind).to_device(device).view([1, -1, 1]);
    Some(sum * count)
}

/// Every local head's output side by side, `[B, sum of m_i, 3]` (normalised units): a joint
/// output by two heads appears twice. Empty `[B, 0, 3]` never occurs: callers check for heads.
fn local_outputs(out: &Outputs) -> Tensor {
    let parts: Vec<Tensor> = out.local.iter().flatten().map(|l| l.view([l.size()[0], -1, 3])).collect();
    Tensor::cat(&parts, 1)
}

/// The network's pose before the viewpoint palm: the global pose where the model has one, else
/// the assembled local pose. `[B, J, 3]`, normalised units. The constraints act on it unless
/// `loss.constrain = "branches"`.
pub fn constrained_pose(out: &Outputs, model: &ModelConfig) -> Tensor {
    match &out.global {
        Some(g) => g.view([-1, model.joints.len() as i64, 3]),
        None => assemble_local(out, model).expect("a model without fusion has local heads"),
    }
}

/// Rotation matrices `[B, 3, 3]` of unit quaternions `[B, 4]` (w, x, y, z).
pub fn quaternion_matrix(q: &Tensor) -> Tensor {
    let c = |i: i64| q.select(1, i);
    let (w, x, y, z) = (c(0), c(1), c(2), c(3));
    let rows = [
        [1 - 2 * (&y * &y + &z * &z), 2 * (&x * &y - &w * &z), 2 * (&x * &z + &w * &y)],
        [2 * (&x * &y + &w * &z), 1 - 2 * (&x * &x + &z * &z), 2 * (&y * &z - &w * &x)],
        [2 * (&x * &z - &w * &y), 2 * (&y * &z + &w * &x), 1 - 2 * (&x * &x + &y * &y)],
    ];
    let rows: Vec<Tensor> = rows.into_iter().map(|r| Tensor::stack(&r, 1)).collect();
    Tensor::stack(&rows, 1)
}

/// The final pose: the constrained pose, with its palm joints taken from the viewpoint (the
/// template rotated by the quaternion, placed at the predicted palm's centroid) when the model
/// is 7:6+palm. `template`: `[P, 3]` centred palm (the P joints of `model.viewpoint_joints()`),
/// normalised units.
pub fn final_pose(out: &Outputs, model: &ModelConfig, template: &Tensor) -> Tensor {
    let pose = constrained_pose(out, model);
    match (&out.quaternion, model.palm_from_viewpoint) {
        (Some(q), true) => {
            let palm_idx = index(&model.viewpoint_joints(), pose.device());
            let centroid = pose.index_select(1, &palm_idx).mean_dim([1i64].as_slice(), true, None); // [B, 1, 3]
            let r = quaternion_matrix(q); // [B, 3, 3]
            let palm = template.to_kind(pose.kind()).matmul(&r.transpose(1, 2)) + centroid; // [B, P, 3]
            pose.index_copy(1, &palm_idx, &palm)
        }
        _ => pose,
    }
}

/// L_app of poses `[B, J, 3]` (mm relative to the centre): (true hinge value, surrogate), each
/// summed over the batch.
pub fn appearance(pose_mm: &Tensor, batch: &BatchTensors) -> (Tensor, Tensor) {
    let s = batch.input_size as f64;
    let p = &batch.proj;
    let col = |i: i64| p.narrow(1, i, 1); // [B, 1]
    let (mx, my, mz) = (col(0), col(1), col(2));
    let (fx, fy, cx, cy, su, sv) = (col(3), col(4), col(5), col(6), col(7), col(8));
    let x = pose_mm.select(2, 0) + &mx;
    let y = pose_mm.select(2, 1) + &my;
    let z_rel = pose_mm.select(2, 2);
    let z = &z_rel + &mz;
    // The paper's eq. 10: crop coordinates of the projection.
    let u = &fx * &x / &z + &cx;
    let v = &fy * &y / &z + &cy;
    let mu = &fx * &mx / &mz + &cx;
    let mv = &fy * &my / &mz + &cy;
    let uc = (u - mu) * su + s / 2.0;
    let vc = (v - mv) * sv + s / 2.0;
    // A non-finite prediction must reach the NaN check, not an out-of-range gather.
    let (ui, vi) =
        (uc.detach().nan_to_num(-1.0, -1.0, -1.0).round(), vc.detach().nan_to_num(-1.0, -1.0, -1.0).round());
    let inside =
        ui.ge(0.0).logical_and(&ui.le(s - 1.0)).logical_and(&vi.ge(0.0)).logical_and(&vi.le(s - 1.0));
    let idx = (vi.clamp(0.0, s - 1.0) * s + ui.clamp(0.0, s - 1.0)).to_kind(Kind::Int64);
    let image = batch.crop_mm.gather(1, &idx, false);
    let gu = batch.grad.select(1, 0).gather(1, &idx, false);
    let gv = batch.grad.select(1, 1).gather(1, &idx, false);
    let h = s / 2.0;
    let cone = ((&uc - h).square() + (&vc - h).square() + 1e-9).sqrt() * 5.0 + 100.0;
    let surface = image.where_self(&inside, &cone);
    let gap = &surface - &z_rel;
    let violated = gap.detach().gt(0.0).to_kind(gap.kind());
    let value = gap.relu().sum(gap.kind());
    let surrogate_in = gu * &uc + gv * &vc - &z_rel;
    let surrogate_out = &cone - &z_rel;
    let surrogate = (surrogate_in.where_self(&inside, &surrogate_out) * violated).sum(gap.kind());
    (value, surrogate)
}

/// L_dyn of poses `[B, J, 3]` (mm) against the targets `[B, 4, DYN]`, summed over the batch;
/// `chains` are the four fingers' (MCP, PIP, DIP, tip) joints (`HandLayout::dynamics`).
pub fn dynamics(pose_mm: &Tensor, chains: &[[usize; 4]; 4], targets: &Tensor, p: &DynamicsParams) -> Tensor {
    let chains: Vec<usize> = chains.iter().flatten().copied().collect();
    let b = pose_mm.size()[0];
    let f = pose_mm.index_select(1, &index(&chains, pose_mm.device())).view([b, 4, 4, 3]);
    let j = |k: i64| f.select(2, k); // [B, 4, 3]
    let (a, bb, c, d) = (j(0), j(1), j(2), j(3));
    let state = targets.select(2, 0);
    let axis = targets.narrow(2, 1, 3);
    let (first, second) = (targets.select(2, 4), targets.select(2, 5));
    // Smoothed lengths: coincident joints (e.g. at initialisation) give zero, not NaN, gradients.
    let len = |x: &Tensor| (x.square().sum_dim_intlist([-1i64].as_slice(), false, None) + 1e-12).sqrt();
    // e_G is a unit vector (zero for free fingers). A predicted bone or bend shorter than 1 mm
    // (1 mm^2) counts as that long, which keeps the gradient bounded when joints coincide, as
    // they do at initialisation; real bones are 15 mm and more.
    let cosine = |x: &Tensor, floor: f64| {
        (x * &axis).sum_dim_intlist([-1i64].as_slice(), false, None) / len(x).clamp_min(floor)
    };
    let hinge = |x: Tensor| (p.rho - x).relu();
    let (ab, bc, cd, ac, ad) = (&bb - &a, &c - &bb, &d - &c, &c - &a, &d - &a);
    let length = (len(&ab) + len(&bc) + len(&cd) - len(&ad) * (1.0 + p.collinear_tol)).relu();
    let collinear =
        hinge(cosine(&ab, 1.0)) + hinge(cosine(&ac, 1.0)) + hinge(cosine(&ad, 1.0)) + length * p.mu;
    let coplanar = first * hinge(cosine(&ab.linalg_cross(&bc, -1), 1.0))
        + second * hinge(cosine(&ac.linalg_cross(&cd, -1), 1.0));
    let is_collinear = state.eq(0.0).to_kind(pose_mm.kind());
    let is_coplanar = state.eq(1.0).logical_or(&state.eq(2.0)).to_kind(pose_mm.kind());
    (is_collinear * collinear + is_coplanar * coplanar).sum(pose_mm.kind())
}

/// The loss of `out` on `batch`.
pub fn loss(out: &Outputs, batch: &BatchTensors, model: &ModelConfig, w: &LossConfig) -> Loss {
    let n = batch.joints.size()[0] as f64;
    let half = batch.half_cube;
    let unit = 1.0 / (half * half);
    let factors = [w.local * unit, w.global * unit, w.appearance * unit, w.dynamics * unit, w.viewpoint];
    let kind = batch.joints.kind();
    let mut objective = Tensor::zeros([], (kind, batch.joints.device()));
    let mut terms: [Option<Tensor>; 5] = [None, None, None, None, None];
    let mut add = |slot: usize, value: Tensor, objective_part: Option<Tensor>| {
        if factors[slot] > 0.0 {
            objective += objective_part.as_ref().unwrap_or(&value) * (factors[slot] / n);
            terms[slot] = Some(value.detach() / n);
        }
    };
    if w.local > 0.0 {
        let mut sum = Tensor::zeros([], (kind, batch.joints.device()));
        for (slot, local) in out.local.iter().enumerate() {
            let Some(local) = local else { continue };
            let joints = PARTS[slot].local_joints(model.joints.hand(), model.local_palm);
            let gt = batch.joints.index_select(1, &index(&joints, batch.joints.device())).flatten(1, -1);
            sum += (local * half - gt).square().sum(kind);
        }
        add(0, sum, None);
    }
    if let (Some(g), true) = (&out.global, w.global > 0.0) {
        add(1, (g * half - batch.joints.flatten(1, -1)).square().sum(kind), None);
    }
    let branches = w.constrain == Constrained::Branches && out.local.iter().any(Option::is_some);
    let pose_mm = match branches {
        true => assemble_local(out, model).expect("a model with local heads") * half,
        false => constrained_pose(out, model) * half,
    };
    if w.appearance > 0.0 {
        let (value, surrogate) = match branches {
            // Every local output on its own: [B, sum of m, 3] of the branches' joints.
            true => appearance(&(local_outputs(out) * half), batch),
            false => appearance(&pose_mm, batch),
        };
        add(2, value, Some(surrogate));
    }
    if let (Some(chains), true) = (&model.joints.hand().dynamics, w.dynamics > 0.0) {
        add(3, dynamics(&pose_mm, chains, &batch.dynamics, &w.dynamics_params), None);
    }
    if let (Some(q), true) = (&out.quaternion, w.viewpoint > 0.0) {
        let minus = (q - &batch.quaternion).square().sum_dim_intlist([1i64].as_slice(), false, None);
        let plus = (q + &batch.quaternion).square().sum_dim_intlist([1i64].as_slice(), false, None);
        add(4, minus.minimum(&plus).sum(kind), None);
    }
    Loss { objective, terms, weights: factors }
}
