//! Gradient checks of the constraint losses against finite differences (f64):
//! L_app's normals gradient against the smooth definition of the hinge on an analytic surface,
//! and L_dyn against its reference implementation for every finger state; L_dyn is zero on the
//! ground truth.

use handtree_core::finger_dynamics::{DynamicsParams, FingerState, hand_dynamics, hand_loss};
use handtree_core::{
    CameraIntrinsics, Crop, CropSpec, CropTransform, DepthImage, JOINT_COUNT, JointLayout, PalmTemplate,
    palm_of,
};
use handtree_data::{SynthConfig, Synthesizer};
use handtree_model::batch::{BatchData, BatchTensors, SampleScratch, write_sample};
use handtree_model::loss::{appearance, dynamics};
use tch::{Device, Kind, Tensor};

type Joints = [[f64; 3]; JOINT_COUNT];

/// The canonical hand's L_dyn chains.
fn chains() -> [[usize; 4]; 4] {
    JointLayout::Canonical21.hand().dynamics.expect("the canonical hand has four-joint fingers")
}

fn pose_tensor(j: &Joints, centre: [f64; 3]) -> Tensor {
    let flat: Vec<f64> =
        j.iter().flat_map(|p| [p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]]).collect();
    Tensor::from_slice(&flat).view([1, JOINT_COUNT as i64, 3]).set_requires_grad(true)
}

fn grad_of(j: &Joints, centre: [f64; 3], f: impl Fn(&Tensor) -> Tensor) -> (f64, Vec<f64>) {
    let pose = pose_tensor(j, centre);
    let y = f(&pose);
    y.backward();
    let g = pose.grad().view([-1]);
    (y.double_value(&[]), (0..3 * JOINT_COUNT as i64).map(|i| g.double_value(&[i])).collect())
}

/// A tilted plane z = 500 + a x + b y (camera mm) seen by a camera whose crop pixels are
/// exactly image pixels at the centre's depth (s_u = s_v = 1), so the normals' central
/// differences see the plane itself. `fy` of either sign: NYU and the renderer label y up
/// (fy < 0), ICVL y down.
struct Plane {
    cam: CameraIntrinsics,
    centre: [f64; 3],
    spec: CropSpec,
    slope: [f64; 2],
}

impl Plane {
    fn new(fy_sign: f64, slope: [f64; 2]) -> Self {
        let cam = CameraIntrinsics { fx: 300.0, fy: 300.0 * fy_sign, cx: 160.0, cy: 120.0 };
        let spec = CropSpec { cube_mm: 64.0 * 500.0 / 300.0, size: 64 };
        Self { cam, centre: [0.0, 0.0, 500.0], spec, slope }
    }
    /// Depth of the plane along the ray through image position (u, v).
    fn depth_at(&self, u: f64, v: f64) -> f64 {
        let c = &self.cam;
        500.0 / (1.0 - self.slope[0] * (u - c.cx) / c.fx - self.slope[1] * (v - c.cy) / c.fy)
    }
    fn image(&self) -> DepthImage {
        let mm = (0..240 * 320).map(|i| self.depth_at((i % 320) as f64, (i / 320) as f64) as f32).collect();
        DepthImage::from_mm(320, 240, mm)
    }
    /// The smooth definition: sum over joints of max(0, I(u(j), v(j)) - z(j)), I the plane's
    /// exact depth along the joint's ray.
    fn hinge(&self, j: &Joints) -> f64 {
        j.iter()
            .map(|p| {
                let [u, v, _] = self.cam.xyz_to_uvd(*p);
                (self.depth_at(u, v) - p[2]).max(0.0)
            })
            .sum()
    }
    /// The one-sample batch of `joints` on this plane's crop.
    fn batch(&self, joints: &Joints) -> BatchTensors {
        let t = CropTransform::new(self.cam, self.centre, self.spec).unwrap();
        let crop = Crop::new(&self.image(), t);
        let mut batch = BatchData::new(1, 64, self.spec.cube_mm, JOINT_COUNT);
        let template = PalmTemplate::mean_of(&[palm_of(joints)]);
        let layout = JointLayout::Canonical21.hand();
        let dynamics = DynamicsParams::default();
        write_sample(
            &mut batch,
            0,
            &crop,
            layout,
            joints,
            &dynamics,
            (&template, JointLayout::Canonical21.hand().palm),
            &mut SampleScratch::default(),
        );
        BatchTensors::new(&batch, Device::Cpu, Kind::Double)
    }
    /// Joints at image positions `uv(k)`, `dz(k)` mm off the surface (negative: in front).
    fn joints(&self, uv: impl Fn(usize) -> (f64, f64), dz: impl Fn(usize) -> f64) -> Joints {
        std::array::from_fn(|k| {
            let (u, v) = uv(k);
            self.cam.uvd_to_xyz([u, v, self.depth_at(u, v) + dz(k)])
        })
    }
}

/// Finite differences of `f` at `joints` against `grad`, per joint and axis.
fn check_gradient(joints: &Joints, grad: &[f64], f: impl Fn(&Joints) -> f64, what: &str) {
    let h = 1e-4;
    for j in 0..JOINT_COUNT {
        for k in 0..3 {
            let (mut a, mut b) = (*joints, *joints);
            a[j][k] += h;
            b[j][k] -= h;
            let fd = (f(&a) - f(&b)) / (2.0 * h);
            let g = grad[3 * j + k];
            assert!(
                (fd - g).abs() <= 0.02 * fd.abs().max(0.05) + 1e-3,
                "{what}: joint {j} axis {k}: autograd {g} vs fd {fd}"
            );
        }
    }
}

/// On planes sloping along x, along y and both, seen with fy > 0 and fy < 0: the surrogate's
/// gradient is the normals' gradient of the smooth hinge, and the reported value is the hinge.
#[test]
fn appearance_gradient_is_the_normals_gradient_of_the_smooth_hinge() {
    let cases =
        [(1.0, [0.5, 0.0]), (-1.0, [0.5, 0.0]), (1.0, [0.0, 0.4]), (-1.0, [0.0, -0.4]), (-1.0, [0.3, 0.3])];
    for (fy_sign, slope) in cases {
        let plane = Plane::new(fy_sign, slope);
        let what = format!("fy {fy_sign:+}, slope {slope:?}");
        // Joints spread over the crop, half in front of the surface (violating), half behind.
        let joints = plane.joints(
            |k| (140.0 + 2.0 * k as f64, 132.0 - 1.2 * k as f64),
            |k| if k % 2 == 0 { -12.0 } else { 9.0 },
        );
        let bt = plane.batch(&joints);
        let (value, grad) = grad_of(&joints, plane.centre, |pose| appearance(pose, &bt).1);
        let true_value = appearance(&pose_tensor(&joints, plane.centre), &bt).0.double_value(&[]);
        // The value the loss reports is the hinge on the crop (nearest pixel), close to the smooth one.
        let smooth = plane.hinge(&joints);
        assert!((true_value - smooth).abs() < 0.05 * smooth, "{what}: {true_value} vs {smooth}");
        assert!((smooth - 12.0 * 11.0).abs() < 1.0, "{what}: 11 joints 12 mm in front: {smooth}");
        assert!(value.is_finite());
        check_gradient(&joints, &grad, |j| plane.hinge(j), &what);
    }
}

/// Joints that project outside the crop meet the paper's cone background (5 mm per crop pixel
/// from the centre, 100 mm behind it): the value is the hinge against the cone and the
/// objective's gradient is that hinge's own.
#[test]
fn appearance_outside_the_crop_is_the_hinge_against_the_cone() {
    let plane = Plane::new(-1.0, [0.0, 0.0]);
    // 50 to 90 px from the centre pixel: every joint outside the 64 px crop.
    let joints = plane.joints(
        |k| {
            let (a, r) = (k as f64 * 0.3, 50.0 + 2.0 * k as f64);
            (160.0 + r * a.cos(), 120.0 + r * a.sin())
        },
        |k| -3.0 * k as f64,
    );
    let bt = plane.batch(&joints);
    let t = CropTransform::new(plane.cam, plane.centre, plane.spec).unwrap();
    let cone = |j: &Joints| -> f64 {
        j.iter()
            .map(|p| {
                let c = t.forward(*p);
                assert!(c[0] < 0.0 || c[1] < 0.0 || c[0] > 63.0 || c[1] > 63.0, "outside the crop");
                let r = ((c[0] - 32.0).powi(2) + (c[1] - 32.0).powi(2)).sqrt();
                (5.0 * r + 100.0 - (p[2] - plane.centre[2])).max(0.0)
            })
            .sum()
    };
    let value = appearance(&pose_tensor(&joints, plane.centre), &bt).0.double_value(&[]);
    assert!((value - cone(&joints)).abs() < 1e-6 * value, "{value} vs {}", cone(&joints));
    let (_, grad) = grad_of(&joints, plane.centre, |pose| appearance(pose, &bt).1);
    check_gradient(&joints, &grad, cone, "cone");
}

/// A hand whose four fingers are in the four states: index collinear, middle coplanar, ring
/// coplanar with a degenerate bend, pinky free.
fn four_state_hand() -> Joints {
    let mut j = [[0.0; 3]; JOINT_COUNT];
    let fingers: [[[f64; 3]; 4]; 4] = [
        [[20.0, 80.0, 0.0], [20.0, 120.0, 0.0], [20.0, 145.0, 0.0], [20.0, 165.0, 0.0]],
        [[5.0, 85.0, 0.0], [5.0, 125.0, 0.0], [5.0, 140.0, 22.0], [5.0, 135.0, 40.0]],
        [[-10.0, 80.0, 0.0], [-10.0, 120.0, 0.0], [-10.0, 145.0, 0.0], [-10.0, 155.0, 18.0]],
        [[-25.0, 70.0, 0.0], [-25.0, 100.0, 0.0], [-25.0, 112.0, 15.0], [-5.0, 118.0, 25.0]],
    ];
    for (f, chain) in fingers.iter().enumerate() {
        for (k, p) in chain.iter().enumerate() {
            j[5 + 4 * f + k] = [p[0], p[1], p[2] + 600.0];
        }
    }
    for (k, p) in j.iter_mut().take(5).enumerate() {
        *p = [30.0, 20.0 * k as f64, 600.0];
    }
    j
}

fn targets(gt: &Joints, p: &DynamicsParams) -> Tensor {
    let d = hand_dynamics(gt, &chains(), p);
    let v: Vec<f64> = d
        .iter()
        .flat_map(|g| {
            [
                g.state.code() as f64,
                g.axis[0],
                g.axis[1],
                g.axis[2],
                g.first_bend as u8 as f64,
                g.second_bend as u8 as f64,
            ]
        })
        .collect();
    Tensor::from_slice(&v).view([1, 4, 6])
}

#[test]
fn dynamics_gradient_matches_finite_differences_in_every_state() {
    let p = DynamicsParams::default();
    let gt = four_state_hand();
    let states: Vec<FingerState> = hand_dynamics(&gt, &chains(), &p).iter().map(|g| g.state).collect();
    assert_eq!(
        states,
        [FingerState::Collinear, FingerState::Coplanar, FingerState::CoplanarDegenerate, FingerState::Free]
    );
    let tg = targets(&gt, &p);
    // A prediction that violates every active constraint.
    let mut pred = gt;
    for (n, j) in (5..JOINT_COUNT).enumerate() {
        let s = (n as f64 * 1.7).sin();
        pred[j] = [
            pred[j][0] + 18.0 * s,
            pred[j][1] + 6.0 * (n as f64).cos(),
            pred[j][2] + 14.0 * (n as f64 * 0.9).cos(),
        ];
    }
    let centre = [0.0, 0.0, 0.0];
    let (value, grad) = grad_of(&pred, centre, |pose| dynamics(pose, &chains(), &tg, &p));
    let gdyn = hand_dynamics(&gt, &chains(), &p);
    let reference = hand_loss(&pred, &chains(), &gdyn, &p);
    assert!((value - reference).abs() < 1e-9, "torch {value} vs reference {reference}");
    assert!(value > 0.3, "the prediction must violate the constraints: {value}");
    let h = 1e-6;
    let mut checked = 0;
    for j in 5..JOINT_COUNT {
        for k in 0..3 {
            let (mut a, mut b) = (pred, pred);
            a[j][k] += h;
            b[j][k] -= h;
            let fd = (hand_loss(&a, &chains(), &gdyn, &p) - hand_loss(&b, &chains(), &gdyn, &p)) / (2.0 * h);
            let g = grad[3 * j + k];
            assert!((fd - g).abs() < 1e-5 + 1e-4 * fd.abs(), "joint {j} axis {k}: autograd {g} vs fd {fd}");
            checked += usize::from(g != 0.0);
        }
    }
    assert!(checked > 20, "only {checked} non-zero gradients");
    // The free finger (pinky) gets no gradient.
    assert!((17..21).all(|j| (0..3).all(|k| grad[3 * j + k] == 0.0)));
}

#[test]
fn dynamics_is_zero_on_the_ground_truth() {
    let p = DynamicsParams::default();
    let gt = four_state_hand();
    assert_eq!(hand_loss(&gt, &chains(), &hand_dynamics(&gt, &chains(), &p), &p), 0.0);
    let mut s = Synthesizer::new(SynthConfig::default());
    for i in 0..300 {
        let sample = s.generate(4, i);
        let g = hand_dynamics(&sample.joints, &chains(), &p);
        assert_eq!(hand_loss(&sample.joints, &chains(), &g, &p), 0.0, "sample {i}");
        let torch =
            dynamics(&pose_tensor(&sample.joints, [0.0; 3]), &chains(), &targets(&sample.joints, &p), &p);
        assert!(torch.double_value(&[]).abs() < 1e-12, "sample {i}: {}", torch.double_value(&[]));
    }
}
