//! The ONNX export of every variant, run by ONNX Runtime, against the same network in libtorch:
//! every output (local poses, quaternion, global pose) agrees to fp32 rounding, on random
//! weights and on a batch of real crops. Skipped, saying so, where ONNX Runtime is not installed
//! (scripts/setup-torch.sh installs it) unless HANDTREE_REQUIRE_ORT is set, as CI sets it.

use handtree_model::benchmark::sample_batches;
use handtree_model::config::{Preset, RunConfig, Variant};
use handtree_model::network::TreeNet;
use handtree_model::onnx_engine::{OrtNet, available};
use handtree_model::precision::Precision;
use tch::{Device, Kind, Tensor, nn};

fn ort_or_skip() -> bool {
    match available() {
        Ok(()) => true,
        Err(e) if std::env::var_os("HANDTREE_REQUIRE_ORT").is_none() => {
            eprintln!("skipped: {e}");
            false
        }
        Err(e) => panic!("HANDTREE_REQUIRE_ORT is set but {e}"),
    }
}

/// Random weights everywhere, output layers included (they start at zero).
fn randomise(vs: &nn::VarStore) {
    tch::manual_seed(3);
    tch::no_grad(|| {
        for (_, mut t) in vs.variables() {
            let fan_in = t.size()[1..].iter().product::<i64>().max(1) as f64;
            t.copy_(&(Tensor::randn(t.size(), (Kind::Float, Device::Cpu)) * (1.0 / fan_in).sqrt()));
        }
    });
}

/// The largest absolute difference between the two engines' outputs, and the largest output.
fn compare(config: &RunConfig, input: &[f32], batch: usize) -> (f64, f64) {
    let vs = nn::VarStore::new(Device::Cpu);
    let net = TreeNet::new(&vs.root(), &config.model).unwrap();
    randomise(&vs);
    let s = config.model.input_size as i64;
    let x = Tensor::from_slice(input).view([batch as i64, 1, s, s]);
    let want = tch::no_grad(|| net.forward_with(&x, false, Precision::Fp32));
    let got = OrtNet::new(&net, 1).unwrap().run(input, batch).unwrap();
    let pairs: Vec<(&Tensor, &Tensor)> = want
        .local
        .iter()
        .zip(&got.local)
        .filter_map(|(a, b)| match (a, b) {
            (Some(a), Some(b)) => Some((a, b)),
            (None, None) => None,
            _ => panic!("{}: the engines disagree on which local heads exist", config.name),
        })
        .chain(want.quaternion.iter().zip(&got.quaternion))
        .chain(want.global.iter().zip(&got.global))
        .collect();
    assert_eq!(want.quaternion.is_some(), got.quaternion.is_some(), "{}", config.name);
    assert_eq!(want.global.is_some(), got.global.is_some(), "{}", config.name);
    assert!(!pairs.is_empty());
    pairs.iter().fold((0.0, 0.0), |(d, m), (a, b)| {
        assert_eq!(a.size(), b.size(), "{}", config.name);
        let diff = (*a - *b).abs().max().double_value(&[]);
        (f64::max(d, diff), f64::max(m, a.abs().max().double_value(&[])))
    })
}

#[test]
fn every_variant_runs_the_same_in_onnx_runtime_as_in_libtorch() {
    if !ort_or_skip() {
        return;
    }
    for v in Variant::ALL {
        let c = RunConfig::preset(Preset::Tiny).with_variant(v).unwrap();
        let batch = 3;
        let s = c.model.input_size;
        let input: Vec<f32> = (0..batch * s * s).map(|i| ((i * 7919) % 997) as f32 / 997.0 - 0.5).collect();
        let (diff, largest) = compare(&c, &input, batch);
        assert!(diff <= 1e-5 * largest.max(1.0), "{v}: max difference {diff:e} (outputs up to {largest})");
    }
}

#[test]
fn the_cpu_preset_on_real_crops_matches_to_fp32_rounding() {
    if !ort_or_skip() {
        return;
    }
    let c = RunConfig::preset(Preset::Cpu);
    let b = &sample_batches(&c, 1)[0];
    let (diff, largest) = compare(&c, &b.input, b.size);
    eprintln!(
        "cpu preset, batch {}: max |ONNX Runtime - libtorch| = {diff:e} (outputs up to {largest:.3})",
        b.size
    );
    assert!(diff <= 1e-5 * largest.max(1.0), "max difference {diff:e} (outputs up to {largest})");
}
