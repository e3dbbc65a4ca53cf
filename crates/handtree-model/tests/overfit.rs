//! A tiny set overfits: the network memorises 64 synthetic samples to under 2 mm mean error,
//! which shows that the network, the loss and the optimiser fit what they are shown.

use handtree_core::CropRoll;
use handtree_model::Device;
use handtree_model::config::{DataConfig, Preset, RunConfig};
use handtree_model::held_out::training_samples;
use handtree_model::model::Model;
use handtree_model::run_dir::RunDir;
use handtree_model::train::{Silent, train};

#[test]
fn sixty_four_samples_are_memorised_to_under_2_mm() {
    let (mean_mm, _) = memorise(CropRoll::AsSeen);
    assert!(mean_mm < 2.0, "{mean_mm:.2} mm");
}

/// Crops turned upright train and predict in the turned camera and come back to the camera's
/// mm: memorised as well as crops as seen (a target or a prediction left in the wrong frame
/// would be off by the turn, tens of mm).
#[test]
fn sixty_four_samples_turned_upright_are_memorised_to_under_2_mm() {
    let (mean_mm, turned) = memorise(CropRoll::ArmDown);
    assert!(turned >= 48, "only {turned} of 64 crops were turned");
    assert!(mean_mm < 2.0, "{mean_mm:.2} mm");
}

/// Trains the tiny network on 64 samples with crops turned as `roll` says; the mean error on
/// them (mm) and how many of their crops were turned.
fn memorise(roll: CropRoll) -> (f64, usize) {
    let mut c = RunConfig::preset(Preset::Tiny);
    c.model.roll = roll;
    c.model.hidden = 256;
    c.model.fusion_hidden = 256;
    c.model.feature = 64;
    // Pure fitting capacity: crops centred on the labels, no centre network.
    (c.centre.refine, c.centre.jitter) = (false, false);
    if let DataConfig::Synth { repeat, .. } = &mut c.data {
        *repeat = 64;
    }
    let steps: usize = std::env::var("OVERFIT_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(400);
    (
        c.train.batch,
        c.train.steps,
        c.train.lr_steps,
        c.train.eval_every,
        c.train.checkpoint_every,
        c.train.threads,
    ) = (16, steps, vec![steps * 3 / 4], steps, steps, 2);
    let dir = tempfile::tempdir().unwrap();
    train(dir.path(), &c, false, Device::Cpu, &mut Silent).unwrap();
    let model = Model::load(&RunDir::new(dir.path()), Device::Cpu).unwrap();
    let samples = training_samples(&model, 64).unwrap();
    let turned = samples.transforms.iter().filter(|t| t.roll() != 0.0).count();
    let fit = model.score(&samples);
    println!("{roll:?}: mean error on the 64 training samples after {steps} steps: {:.2} mm", fit.mean_mm);
    (fit.mean_mm, turned)
}
