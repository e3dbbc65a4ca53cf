//! Training in bf16 on fp32 master weights: the network's outputs reach the loss as fp32, the
//! gradients of the whole objective (L_loc, L_glob, L_app's surrogate, L_dyn, L_view) reach
//! the fp32 parameters and point where fp32's do, and a bf16 run resumed from its checkpoint
//! ends with exactly the weights of an uninterrupted bf16 run, written in fp32.

use std::collections::HashMap;

use handtree_model::benchmark::sample_batches;
use handtree_model::config::{Preset, RunConfig};
use handtree_model::loss::loss;
use handtree_model::network::TreeNet;
use handtree_model::train::{Silent, train};
use handtree_model::{ConvLayout, DataConfig, Precision};
use tch::{Device, Kind, Tensor, nn};

/// libtorch's random generator is one per process: the two tests, run in parallel threads, would
/// draw each other's weights (the gradient test then compares networks other than its seed's,
/// and failed about one run in ten). Each holds this while it runs.
static GENERATOR: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Two networks of `config` holding the same random weights (output layers included, small, so
/// that every loss term sees a non-trivial pose within the crop), the second computing in bf16.
fn twin_networks(config: &RunConfig) -> ((nn::VarStore, TreeNet), (nn::VarStore, TreeNet)) {
    tch::manual_seed(7);
    let a = nn::VarStore::new(Device::Cpu);
    let net_a = TreeNet::new(&a.root(), &config.model).unwrap();
    tch::no_grad(|| {
        // In name order: the draws do not depend on the hash map's order.
        let mut named: Vec<(String, Tensor)> = a.variables().into_iter().collect();
        named.sort_by(|x, y| x.0.cmp(&y.0));
        for (name, mut t) in named {
            let fan_in = t.size()[1..].iter().product::<i64>() as f64;
            let output = name.contains("out.") || name.contains("quat2");
            let scale = match (t.dim(), output) {
                (1, _) => 0.05,
                (_, true) => 0.1 / fan_in.sqrt(),
                _ => (2.0 / fan_in).sqrt(),
            };
            t.copy_(&(Tensor::randn(t.size(), (Kind::Float, Device::Cpu)) * scale));
        }
    });
    let b = nn::VarStore::new(Device::Cpu);
    let mut net_b = TreeNet::new(&b.root(), &config.model).unwrap();
    let from_a: HashMap<String, Tensor> = a.variables();
    tch::no_grad(|| {
        for (name, mut t) in b.variables() {
            t.copy_(&from_a[&name]);
        }
    });
    net_b.set_precision(Precision::Bf16, ConvLayout::Auto, Device::Cpu);
    ((a, net_a), (b, net_b))
}

#[test]
fn bf16_gradients_of_the_whole_objective_follow_fp32s() {
    let _alone = GENERATOR.lock().unwrap_or_else(|p| p.into_inner());
    let config = RunConfig::preset(Preset::Cpu);
    let batch = &sample_batches(&config, 1)[0];
    let bt = handtree_model::batch::BatchTensors::new(batch, Device::Cpu, Kind::Float);
    let ((vs32, net32), (vs16, net16)) = twin_networks(&config);
    let mut grads = Vec::new();
    let mut terms = Vec::new();
    for (vs, net) in [(&vs32, &net32), (&vs16, &net16)] {
        // Without dropout: its masks are draws, not arithmetic.
        let out = net.forward(&bt.input, false);
        for t in out.local.iter().flatten().chain(&out.quaternion).chain(&out.global) {
            assert_eq!(t.kind(), Kind::Float, "outputs reach the loss in fp32");
        }
        let l = loss(&out, &bt, &config.model, &config.loss);
        out.backward(&l.objective);
        terms.push(l.values());
        let mut named: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
        named.sort_by(|x, y| x.0.cmp(&y.0));
        for (name, p) in &named {
            assert_eq!(p.kind(), Kind::Float, "{name}: master weights stay fp32");
            assert!(p.grad().defined(), "{name}: no gradient reached the fp32 weight");
        }
        grads.push(named.into_iter().map(|(n, p)| (n, p.grad().to_kind(Kind::Double))).collect::<Vec<_>>());
    }
    assert!(net16.precision().is_bf16() && !net32.precision().is_bf16());
    // Every term is present in both and agrees to bf16's precision (8 bits of mantissa).
    let (a, b) = (&terms[0], &terms[1]);
    for ((name, x), (_, y)) in a.named().into_iter().zip(b.named()) {
        assert!(x > 0.0, "{name} is zero: the test would not see its gradient");
        assert!((x - y).abs() <= 0.03 * x.abs(), "{name}: fp32 {x} vs bf16 {y}");
    }
    // Per parameter, the bf16 gradient points where the fp32 one does.
    let (mut dot, mut n32, mut n16) = (0.0, 0.0, 0.0);
    for ((name, g32), (_, g16)) in grads[0].iter().zip(&grads[1]) {
        let d = (g32 * g16).sum(Kind::Double).double_value(&[]);
        let (a, b) = (
            g32.square().sum(Kind::Double).double_value(&[]),
            g16.square().sum(Kind::Double).double_value(&[]),
        );
        if a > 0.0 {
            let cosine = d / (a.sqrt() * b.sqrt());
            assert!(cosine > 0.99, "{name}: cosine {cosine:.4} between the fp32 and bf16 gradients");
        }
        (dot, n32, n16) = (dot + d, n32 + a, n16 + b);
    }
    let cosine = dot / (n32.sqrt() * n16.sqrt());
    assert!(cosine > 0.995, "whole gradient: cosine {cosine:.5}");
    assert!((n16.sqrt() / n32.sqrt() - 1.0).abs() < 0.03, "gradient norms {} vs {}", n32.sqrt(), n16.sqrt());
}

/// The tiny preset on 64 cycled synthetic frames, in bf16, for `steps` steps (lr drop at 30).
fn bf16_config(steps: usize) -> RunConfig {
    let mut c = RunConfig::preset(Preset::Tiny);
    c.train.precision = Precision::Bf16;
    (c.train.steps, c.train.lr_steps, c.train.checkpoint_every, c.train.eval_every) =
        (steps, vec![30], 10, 20);
    if let DataConfig::Synth { repeat, .. } = &mut c.data {
        *repeat = 64;
    }
    c
}

#[test]
fn a_resumed_bf16_run_ends_with_the_uninterrupted_weights_in_fp32() {
    let _alone = GENERATOR.lock().unwrap_or_else(|p| p.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let (whole, split) = (dir.path().join("whole"), dir.path().join("split"));
    let s = train(&whole, &bf16_config(40), false, Device::Cpu, &mut Silent).unwrap();
    assert_eq!(s.precision, Precision::Bf16);
    // The second run stops at step 20, then its config asks for 40 and it resumes.
    train(&split, &bf16_config(20), false, Device::Cpu, &mut Silent).unwrap();
    let cfg = std::fs::read_to_string(split.join("config.toml")).unwrap();
    assert!(cfg.contains("precision = \"bf16\""), "the run folder records its precision:\n{cfg}");
    std::fs::write(split.join("config.toml"), cfg.replace("\nsteps = 20\n", "\nsteps = 40\n")).unwrap();
    std::fs::remove_file(split.join("model.safetensors")).unwrap();
    let r = train(&split, &bf16_config(40), true, Device::Cpu, &mut Silent).unwrap();
    assert_eq!((r.steps, r.session_steps), (40, 20));
    let read = |p: &std::path::Path| -> HashMap<String, Tensor> {
        Tensor::read_safetensors(p.join("model.safetensors")).unwrap().into_iter().collect()
    };
    let (a, b) = (read(&whole), read(&split));
    assert_eq!(a.len(), b.len());
    for (name, t) in &a {
        assert_eq!(t.kind(), Kind::Float, "{name}: weights are written in fp32");
        assert!(t.equal(&b[name]), "{name}: the resumed bf16 run's weights differ");
    }
    // The metrics say what the run computed in.
    let metrics = std::fs::read_to_string(whole.join("metrics.jsonl")).unwrap();
    assert!(metrics.lines().all(|l| l.contains("\"precision\":\"bf16\"")), "{metrics}");
}
