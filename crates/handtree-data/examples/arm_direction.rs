//! How well each estimate of the arm turns crops upright (`model.roll`), on synthetic frames of
//! a stream no training draws (seed 77), both distributions. Each frame is cropped as the
//! network reads it (the cpu preset's 300 mm cube, 96 px) around the labels' palm centre, and
//! the arm's direction from the depth ([`handtree_core::upright::arm_direction`]) is set against
//! the hand's own axis, the direction from the middle finger's knuckle to the wrist in the
//! crop (the labels). After the turn that difference is what rotation the network still has
//! to learn, so its spread is the figure: the median and p90 of its size, and the frames off
//! by more than 30 and 60 degrees (wrist flexion makes part of it, for every estimate alike).
//! The third distribution is today's hands with the wrist's anatomical range
//! (`WristRange::ANATOMICAL`): how far a bent wrist turns the hand from its arm.
//! A crop whose arm is not found stays as seen and counts with the view's own roll.
//! Run: `cargo run --release -p handtree-data --example arm_direction -- [FRAMES]`.

use handtree_core::upright::{ArmEstimate, arm_direction};
use handtree_core::{Crop, CropSpec, CropTransform, palm_centre};
use handtree_data::synth::pose_sampler::WristRange;
use handtree_data::{SynthConfig, Synthesizer};
use rayon::prelude::*;

/// The canonical joints whose direction is the hand's axis: middle finger MCP to the wrist.
const WRIST: usize = 0;
const MIDDLE_MCP: usize = 9;

fn main() {
    let frames: u64 = std::env::args().nth(1).map_or(2000, |a| a.parse().expect("FRAMES: a count"));
    let spec = CropSpec { cube_mm: 300.0, size: 96 };
    println!(
        "distribution  estimate         found   median  p90     >30 deg  >60 deg   (of {frames} frames)"
    );
    let mut bent = SynthConfig::default();
    bent.shape.wrist_deg = WristRange::ANATOMICAL;
    let estimates =
        [("all crossings", ArmEstimate::AllCrossings), ("widest crossing", ArmEstimate::WidestCrossing)];
    for (name, config) in
        [("hand-only", SynthConfig::default()), ("realistic", SynthConfig::realistic()), ("hand+wrist", bent)]
    {
        // Per frame: the hand's axis in the crop, and each estimate's direction (None: no arm).
        let rows: Vec<(f64, [Option<f64>; 2])> = (0..frames)
            .into_par_iter()
            .map_init(
                || Synthesizer::new(config.clone()),
                |s, i| {
                    let sample = s.generate(77, i);
                    let t = CropTransform::new(config.camera, palm_centre(&sample.joints), spec).ok()?;
                    let crop = Crop::new(s.depth(), t);
                    let [wu, wv, _] = t.forward(sample.joints[WRIST]);
                    let [mu, mv, _] = t.forward(sample.joints[MIDDLE_MCP]);
                    let axis = (wv - mv).atan2(wu - mu);
                    let est = estimates.map(|(_, e)| arm_direction(&crop, e));
                    Some((axis, est))
                },
            )
            .flatten()
            .collect();
        for (k, (label, _)) in estimates.iter().enumerate() {
            // Where no arm is found the crop stays as seen: its hand is as far from upright as
            // the view left it (the arm down is +v, pi/2).
            let found = rows.iter().filter(|(_, est)| est[k].is_some()).count();
            let mut off: Vec<f64> = rows
                .iter()
                .map(|(axis, est)| {
                    let a = est[k].unwrap_or(std::f64::consts::FRAC_PI_2);
                    (a - axis).sin().atan2((a - axis).cos()).abs().to_degrees()
                })
                .collect();
            off.sort_by(f64::total_cmp);
            let at =
                |q: f64| off.get(((off.len() as f64 * q) as usize).min(off.len().saturating_sub(1))).copied();
            let over = |deg: f64| off.iter().filter(|&&d| d > deg).count();
            println!(
                "{name:<13} {label:<16} {:<7} {:<7.1} {:<7.1} {:<8} {:<8}",
                found,
                at(0.5).unwrap_or(f64::NAN),
                at(0.9).unwrap_or(f64::NAN),
                over(30.0),
                over(60.0)
            );
        }
    }
}
