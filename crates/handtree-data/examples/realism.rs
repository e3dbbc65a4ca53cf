//! The realism of the synthetic hands, measured on the real NYU frames shipped in
//! `data/nyu/real`: for each frame the renderer's hand is fitted to the labelled joints (inverse
//! kinematics), rendered with NYU's camera through a sensor (the Kinect-like effects of earlier
//! versions, and the Kinect v1 structured-light model), and compared with the real frame inside
//! the 300 mm cube around the labelled palm: the silhouette IoU and the median depth residual
//! where both see the hand. The labels do not give the wrist's bend: the fit's forearm is
//! straight, and the last two columns turn it within the symmetric 30 degrees of today's
//! distribution and within the anatomical range (`WristRange`) to where it best covers the
//! frame's forearm (`fit_wrist`, setting 3's look). Run it before and after a renderer change:
//!
//!     cargo run --release -p handtree-data --example realism [-- DATA_DIR]

use std::path::PathBuf;

use handtree_core::{CameraIntrinsics, Dataset, JointLayout};
use handtree_data::read_depth;
use handtree_data::synth::fit::{FitTargets, Look, compare, fit_hand, fit_wrist};
use handtree_data::synth::pose_sampler::WristRange;
use handtree_data::synth::{HandSurface, SensorModel};
use nalgebra::Vector3;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../data/nyu/real"));
    let names = std::fs::read_to_string(dir.join("frames.txt"))?;
    let labels = std::fs::read_to_string(dir.join("labels_uvd.txt"))?;
    let nyu = Dataset::Nyu.camera();
    // The renderer's camera: y down.
    let camera = CameraIntrinsics { fx: nyu.fx.abs(), fy: nyu.fy.abs(), ..nyu };
    let to_xyz = |u: f64, v: f64, d: f64| {
        Vector3::new((u - camera.cx) * d / camera.fx, (v - camera.cy) * d / camera.fy, d)
    };
    // The renderer's settings compared: (name, finger and palm thickness, sensor, surface).
    let (capsules, blended) = (HandSurface::Capsules, HandSurface::Blended { radius_mm: 8.0 });
    let settings = [
        ("today: thickness 1.0, Kinect-like effects", 1.0, None, capsules),
        ("today's hand, kinect_v1 model", 1.0, Some(SensorModel::KinectV1), capsules),
        ("realistic: adult thickness 1.15 (ADULT's middle), Kinect-like effects", 1.15, None, capsules),
        ("adult thickness 1.15, kinect_v1", 1.15, Some(SensorModel::KinectV1), capsules),
        ("today's hand, blended surface (8 mm fillets)", 1.0, None, blended),
        (
            "adult thickness 1.15, kinect_v1, blended surface (8 mm fillets)",
            1.15,
            Some(SensorModel::KinectV1),
            blended,
        ),
    ];
    for (k, (name, ..)) in settings.iter().enumerate() {
        println!("setting {k}: {name}");
    }
    let wrists = [
        ("the wrist within the symmetric 30 degrees", WristRange::Symmetric(30.0)),
        ("the wrist within its anatomical range", WristRange::ANATOMICAL),
    ];
    for (k, (name, _)) in wrists.iter().enumerate() {
        println!("setting {}: setting 3, {name} (fitted to the frame's forearm)", settings.len() + k);
    }
    println!("frame                          fit rms (mm)  hand    IoU / median residual (mm) per setting");
    let mut sums = vec![[0.0f64; 2]; settings.len() + wrists.len()];
    let mut frames = 0usize;
    for (line, name) in labels.lines().zip(names.lines()) {
        let values: Vec<f64> = line.split_whitespace().map(str::parse).collect::<Result<_, _>>()?;
        if values.len() != 42 {
            return Err(format!(
                "{}: a line of {} values, not 42",
                dir.join("labels_uvd.txt").display(),
                values.len()
            )
            .into());
        }
        let nyu14: Vec<Vector3<f64>> = values.chunks(3).map(|p| to_xyz(p[0], p[1], p[2])).collect();
        let mut joints: [Option<Vector3<f64>>; 21] =
            std::array::from_fn(|c| JointLayout::Nyu14.hand().canonical[c].map(|i| nyu14[i]));
        // NYU's wrist sides (ulnar 11, radial 12): their midpoint is the wrist, their direction
        // points to the thumb's side.
        joints[0] = Some((nyu14[11] + nyu14[12]) / 2.0);
        let targets = FitTargets { joints, thumb_side: Some((nyu14[12] - nyu14[11]).normalize()) };
        let Some(hand) = fit_hand(&targets) else { continue };
        let real = read_depth(Dataset::Nyu, &dir.join(name))?;
        let mut row =
            format!("{name:30} {:>12.1}  {:6}", hand.rms_mm, if hand.left { "left" } else { "right" });
        for (k, (_, thickness, sensor, surface)) in settings.iter().enumerate() {
            let mut hand = hand;
            hand.shape.thickness = *thickness;
            let m = compare(
                &hand,
                &real,
                &camera,
                Look { sensor: *sensor, surface: *surface },
                nyu14[13],
                300.0,
                1,
            );
            row += &format!("  {:.3} / {:.1}", m.silhouette_iou, m.median_residual_mm);
            sums[k][0] += m.silhouette_iou;
            sums[k][1] += m.median_residual_mm;
        }
        let (_, thickness, sensor, surface) = settings[3];
        let look = Look { sensor, surface };
        let mut hand = hand;
        hand.shape.thickness = thickness;
        for (k, (_, range)) in wrists.iter().enumerate() {
            let against = |h: &_| compare(h, &real, &camera, look, nyu14[13], 300.0, 1);
            let (turned, m) = fit_wrist(&hand, range, against);
            let [fe, dev] = turned.shape.wrist.map(f64::to_degrees);
            row += &format!("  {:.3} / {:.1} ({fe:+.0}, {dev:+.0})", m.silhouette_iou, m.median_residual_mm);
            sums[settings.len() + k][0] += m.silhouette_iou;
            sums[settings.len() + k][1] += m.median_residual_mm;
        }
        println!("{row}");
        frames += 1;
    }
    let n = frames.max(1) as f64;
    let mean: Vec<String> = sums.iter().map(|s| format!("{:.3} / {:.1}", s[0] / n, s[1] / n)).collect();
    println!("mean{:>42}  {}", "", mean.join("  "));
    Ok(())
}
