//! A tiny set overfits: the network memorises 64 synthetic samples to under 2 mm mean error,
//! which shows that the network, the loss and the optimiser fit what they are shown.

use handtree_model::Device;
use handtree_model::config::{DataConfig, Preset, RunConfig};
use handtree_model::held_out::training_samples;
use handtree_model::model::Model;
use handtree_model::run_dir::RunDir;
use handtree_model::train::{Silent, train};

#[test]
fn sixty_four_samples_are_memorised_to_under_2_mm() {
    let mut c = RunConfig::preset(Preset::Tiny);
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
    let fit = model.score(&training_samples(&model, 64).unwrap());
    println!("mean error on the 64 training samples after {steps} steps: {:.2} mm", fit.mean_mm);
    assert!(fit.mean_mm < 2.0, "{:.2} mm", fit.mean_mm);
}
