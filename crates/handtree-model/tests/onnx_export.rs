//! The ONNX export of every variant, run by ONNX Runtime, against the same network in libtorch:
//! every output (local poses, quaternion, global pose) agrees to fp32 rounding, on random
//! weights and on a batch of real crops; the inference graph (the outputs the final pose reads)
//! predicts what the whole graph does, to 1e-5 mm. Skipped, saying so, where ONNX Runtime is not installed
//! (scripts/setup-torch.sh installs it) unless HANDTREE_REQUIRE_ORT is set, as CI sets it.

use handtree_model::benchmark::sample_batches;
use handtree_model::config::{PalmHead, Preset, RunConfig, Variant};
use handtree_model::network::{Heads, TreeNet};
use handtree_model::onnx::Mode;
use handtree_model::onnx_engine::{OrtNet, available, export_as};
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
        // In name order: the draws do not depend on the hash map's order.
        let mut named: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        for (_, mut t) in named {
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
    let got = OrtNet::from_bytes(&export_as(&net, Mode::Float, Heads::All), s, 1)
        .unwrap()
        .run(input, batch)
        .unwrap();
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
    // Every variant, and the viewpoint variants with the paper's palm heads besides.
    let configs = Variant::ALL.into_iter().flat_map(|v| {
        let c = RunConfig::preset(Preset::Tiny).with_variant(v).unwrap();
        let paper = c.model.viewpoint.then(|| {
            let mut p = c.clone();
            p.model.palm_head = PalmHead::Paper;
            p.name += " (paper palm head)";
            p
        });
        std::iter::once(c).chain(paper)
    });
    for c in configs {
        let v = &c.name;
        let batch = 3;
        let s = c.model.input_size;
        let input: Vec<f32> = (0..batch * s * s).map(|i| ((i * 7919) % 997) as f32 / 997.0 - 0.5).collect();
        let (diff, largest) = compare(&c, &input, batch);
        assert!(diff <= 1e-5 * largest.max(1.0), "{v}: max difference {diff:e} (outputs up to {largest})");
    }
}

/// Every variant's final pose (mm, a 300 mm cube) from the inference graph, in ONNX Runtime
/// and in libtorch's `forward_pose`, against the whole graph's on the same engine.
#[test]
fn the_inference_graph_predicts_what_the_whole_graph_does() {
    use handtree_model::loss::final_pose;
    if !ort_or_skip() {
        return;
    }
    for v in Variant::ALL {
        let mut c = RunConfig::preset(Preset::Tiny).with_variant(v).unwrap();
        if c.model.viewpoint {
            c.model.palm_from_viewpoint = true;
        }
        let vs = nn::VarStore::new(Device::Cpu);
        let net = TreeNet::new(&vs.root(), &c.model).unwrap();
        randomise(&vs);
        let (batch, s) = (3usize, c.model.input_size);
        let input: Vec<f32> = (0..batch * s * s).map(|i| ((i * 7919) % 997) as f32 / 997.0 - 0.5).collect();
        let x = Tensor::from_slice(&input).view([batch as i64, 1, s as i64, s as i64]);
        // A palm template (normalised units) for the variants that take the palm from it.
        let t = Tensor::randn([c.model.viewpoint_joints().len() as i64, 3], (Kind::Float, Device::Cpu)) * 0.3;
        let mm = |o: &handtree_model::network::Outputs| final_pose(o, &c.model, &t) * 150.0;
        // Each engine against its own whole graph (the engines differ by fp32 rounding).
        let whole_torch = tch::no_grad(|| net.forward_with(&x, false, Precision::Fp32));
        let whole_graph = OrtNet::from_bytes(&export_as(&net, Mode::Float, Heads::All), s as i64, 1)
            .unwrap()
            .run(&input, batch)
            .unwrap();
        let pose_graph = OrtNet::new(&net, 1).unwrap().run(&input, batch).unwrap();
        let pose_torch = tch::no_grad(|| net.forward_pose(&x));
        for (engine, whole, pose) in
            [("ONNX Runtime", &whole_graph, &pose_graph), ("libtorch", &whole_torch, &pose_torch)]
        {
            let d = (mm(whole) - mm(pose)).abs().max().double_value(&[]);
            assert!(d <= 1e-5, "{}: {engine}'s inference graph differs by {d:e} mm", c.name);
        }
        if c.model.fusion {
            assert!(pose_graph.local.iter().all(Option::is_none), "{}: no local heads at inference", c.name);
        }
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

/// `.venv/bin/python` of the workspace (setup-torch.sh makes it; torch is in it).
fn venv_python() -> Option<std::path::PathBuf> {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python");
    p.is_file().then_some(p)
}

#[test]
fn exported_files_give_libtorchs_outputs_in_pytorch_and_in_onnx_runtime() {
    for palm_head in [PalmHead::Compact, PalmHead::Paper] {
        exported_files_match(palm_head);
    }
}

fn exported_files_match(palm_head: PalmHead) {
    use handtree_core::PalmTemplate;
    use handtree_model::export::{ExportFormat, export};
    use handtree_model::model::Model;
    let mut c = RunConfig::preset(Preset::Tiny).with_variant(Variant::M7Palm).unwrap();
    c.model.fusion = true;
    c.model.palm_head = palm_head;
    let palm = PalmTemplate::mean_of(&[vec![
        [0.0, 0.0, 0.0],
        [24.0, 22.0, 8.0],
        [26.0, 82.0, 0.0],
        [-27.0, 70.0, 0.0],
    ]]);
    let model = Model::new(&c, palm, Device::Cpu).unwrap();
    randomise(&model.vs);
    let dir = tempfile::tempdir().unwrap();
    let (onnx, st) = (dir.path().join("net.onnx"), dir.path().join("net.safetensors"));
    export(&model, ExportFormat::Onnx, &onnx).unwrap();
    export(&model, ExportFormat::Safetensors, &st).unwrap();
    let (batch, s) = (2usize, c.model.input_size);
    let input: Vec<f32> = (0..batch * s * s).map(|i| ((i * 31) % 101) as f32 / 101.0 - 0.5).collect();
    let x = Tensor::from_slice(&input).view([batch as i64, 1, s as i64, s as i64]);
    let want = tch::no_grad(|| model.net.forward_with(&x, false, Precision::Fp32));
    let mut expected: Vec<(String, Tensor)> = handtree_model::network::PARTS
        .iter()
        .zip(&want.local)
        .filter_map(|(p, t)| t.as_ref().map(|t| (format!("local.{}", p.name()), t.shallow_clone())))
        .collect();
    expected.extend(want.quaternion.iter().map(|t| ("quaternion".to_string(), t.shallow_clone())));
    expected.extend(want.global.iter().map(|t| ("global".to_string(), t.shallow_clone())));
    assert!(expected.len() >= 3, "local poses, the quaternion and the global pose");

    // PyTorch, from the safetensors file alone.
    if let Some(python) = venv_python() {
        let raw = dir.path().join("input.f32");
        std::fs::write(&raw, input.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>()).unwrap();
        let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/handtree_model.py");
        let o = std::process::Command::new(python)
            .arg(script)
            .arg(&st)
            .args(["--input", raw.to_str().unwrap(), "--batch", "2"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let got: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(got.as_object().unwrap().len(), expected.len(), "{got}");
        for (name, t) in &expected {
            let rows = got[name].as_array().unwrap_or_else(|| panic!("PyTorch gave no {name}"));
            let flat: Vec<f32> = rows
                .iter()
                .flat_map(|r| r.as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32))
                .collect();
            let diff =
                (t - Tensor::from_slice(&flat).view(t.size().as_slice())).abs().max().double_value(&[]);
            assert!(diff < 1e-5, "{name}: PyTorch differs by {diff:e}");
        }
    } else {
        eprintln!("PyTorch check skipped: no .venv/bin/python (run scripts/setup-torch.sh)");
    }

    // ONNX Runtime, from the .onnx file alone.
    if ort_or_skip() {
        let net = OrtNet::from_bytes(&std::fs::read(&onnx).unwrap(), s as i64, 1).unwrap();
        let got = net.run(&input, batch).unwrap();
        for (a, b) in want.local.iter().zip(&got.local).filter_map(|(a, b)| a.as_ref().zip(b.as_ref())) {
            assert!((a - b).abs().max().double_value(&[]) < 1e-5);
        }
        let (qa, qb) = (want.quaternion.unwrap(), got.quaternion.unwrap());
        assert!((qa - qb).abs().max().double_value(&[]) < 1e-5);
        let (ga, gb) = (want.global.unwrap(), got.global.unwrap());
        assert!((ga - gb).abs().max().double_value(&[]) < 1e-5);
    }
}

#[test]
fn the_int8_graph_calibrated_on_crops_stays_near_fp32() {
    int8_stays_near_fp32(None);
}

/// A layer whose ReLU never fires on the calibration crops (here the palm's global hidden layer,
/// which feeds the fusion; in a 40,000-step network it died by itself) has an empty range: the
/// fusion's concatenation must keep its other inputs' ranges. Its nominal 0..255 range made the
/// int8 pose of that network 104 mm off where fp32 was 13 mm.
#[test]
fn a_layer_that_never_fires_leaves_the_int8_graph_near_fp32() {
    int8_stays_near_fp32(Some("heads.palm.global.fc2"));
}

/// The cpu preset's network with random weights (and the layer `dead`, if any, made never to
/// fire: zero weights, a negative bias), calibrated on one batch of crops and compared with
/// fp32 on another.
fn int8_stays_near_fp32(dead: Option<&str>) {
    use handtree_model::onnx_engine::calibrate;
    if !ort_or_skip() {
        return;
    }
    let c = RunConfig::preset(Preset::Cpu);
    let batches = sample_batches(&c, 2);
    let vs = nn::VarStore::new(Device::Cpu);
    let net = TreeNet::new(&vs.root(), &c.model).unwrap();
    randomise(&vs);
    if let Some(layer) = dead {
        let vars = vs.variables();
        tch::no_grad(|| {
            let _ = vars[&format!("{layer}.weight")].shallow_clone().zero_();
            let _ = vars[&format!("{layer}.bias")].shallow_clone().fill_(-1.0);
        });
    }
    // Calibrated on one batch, tested on the other.
    let ranges = calibrate(&net, &batches[0].input, Heads::Pose).unwrap();
    assert!(ranges.contains_key("tree.root.0") && ranges.contains_key("fusion.fc"), "{:?}", ranges.keys());
    if let Some(layer) = dead {
        let r = ranges[layer];
        assert_eq!((r.min, r.max), (0.0, 0.0), "{layer} fires");
    }
    // The input stays fp32: the first block convolves in fp32 and is quantised after its pool.
    assert!(!ranges.contains_key("input"), "{:?}", ranges.keys());
    let s = c.model.input_size as i64;
    let int8 = OrtNet::from_bytes(&export_as(&net, Mode::Int8(ranges), Heads::Pose), s, 1).unwrap();
    let fp32 = OrtNet::new(&net, 1).unwrap();
    let test = &batches[1];
    let (a, b) = (fp32.run(&test.input, test.size).unwrap(), int8.run(&test.input, test.size).unwrap());
    let (ga, gb) = (a.global.unwrap(), b.global.unwrap());
    let spread = ga.std(true).double_value(&[]);
    let err = (&ga - &gb).square().mean(Kind::Float).sqrt().double_value(&[]);
    eprintln!(
        "int8 vs fp32 ({dead:?} dead), global pose: rms difference {err:.4} against a spread of {spread:.4}"
    );
    assert!(err < 0.05 * spread, "int8 rms difference {err} against a spread of {spread}");
    assert!(err > 0.0, "the int8 graph computed exactly in fp32: nothing was quantised");
}

/// The centre network's passes in ONNX Runtime refine centres as libtorch does, to fp32 rounding.
#[test]
fn the_centre_network_refines_the_same_in_onnx_runtime() {
    use handtree_data::{SynthConfig, Synthesizer};
    use handtree_model::centre_net::{CentreConfig, CentreNet};
    if !ort_or_skip() {
        return;
    }
    let config = CentreConfig::default();
    let mut net = CentreNet::new(&config, Device::Cpu);
    tch::manual_seed(5);
    tch::no_grad(|| {
        for (_, mut t) in net.variables() {
            let fan_in = t.size()[1..].iter().product::<i64>().max(1) as f64;
            t.copy_(&(Tensor::randn(t.size(), (Kind::Float, Device::Cpu)) * (0.5 / fan_in).sqrt()));
        }
    });
    let synth = SynthConfig::default();
    let mut s = Synthesizer::new(synth.clone());
    let frames: Vec<(handtree_core::DepthImage, [f64; 3])> = (0..4)
        .map(|i| {
            let sample = s.generate(11, i);
            (s.depth().clone(), handtree_core::palm_centre(&sample.joints))
        })
        .collect();
    let pairs: Vec<_> = frames.iter().map(|(d, c)| (d, [c[0] + 20.0, c[1] - 15.0, c[2] + 30.0])).collect();
    let torch = net.refine(&pairs, &synth.camera);
    net.use_onnx_runtime(1, None).unwrap();
    let ort = net.refine(&pairs, &synth.camera);
    let moved =
        torch.iter().zip(&pairs).map(|(a, (_, b))| (0..3).map(|k| (a[k] - b[k]).abs()).fold(0.0, f64::max));
    assert!(moved.fold(0.0, f64::max) > 1.0, "the random network moves the centres");
    for (a, b) in torch.iter().zip(&ort) {
        let d = (0..3).map(|k| (a[k] - b[k]).abs()).fold(0.0, f64::max);
        assert!(d < 1e-3, "ONNX Runtime's centre differs by {d} mm");
    }
    // The hand score chooses the same candidates in both engines: each frame's own palm, moved,
    // and the other frames'.
    assert!(net.scores());
    let candidates: Vec<Vec<[f64; 3]>> =
        (0..4).map(|i| (0..4).map(|k| pairs[(i + k) % 4].1).collect()).collect();
    let offered: Vec<_> = pairs.iter().zip(&candidates).map(|((d, _), c)| (*d, &c[..])).collect();
    let on_ort = net.choose(&offered, &synth.camera);
    // int8, calibrated on these frames' candidates: near fp32, and a copy for another thread
    // refines as the original does, bit for bit.
    let int8 = net.quantise(&offered, &synth.camera).unwrap();
    assert!(int8.fine.is_some(), "the default network has a fine pass");
    let mut q = net.try_clone(1).unwrap();
    q.use_onnx_runtime(1, Some(int8)).unwrap();
    assert!(q.is_int8() && !net.is_int8());
    let quantised = q.refine(&pairs, &synth.camera);
    let moved =
        ort.iter().zip(&pairs).map(|(a, (_, b))| (0..3).map(|k| (a[k] - b[k]).abs()).fold(0.0, f64::max));
    let moved = moved.fold(0.0, f64::max);
    let off =
        quantised.iter().zip(&ort).map(|(a, b)| (0..3).map(|k| (a[k] - b[k]).abs()).fold(0.0, f64::max));
    let off = off.fold(0.0, f64::max);
    assert!(off > 0.0 && off < 0.05 * moved, "int8 centres {off} mm off fp32's, of a {moved} mm move");
    assert_eq!(q.try_clone(1).unwrap().refine(&pairs, &synth.camera), quantised);
    assert_eq!(q.choose(&offered, &synth.camera), on_ort, "int8 chooses the same candidates");
    net.use_libtorch();
    assert_eq!(net.choose(&offered, &synth.camera), on_ort);
}
