//! `handtree bench`: the speed numbers of the network, measured in one run: training images/s
//! of the `cpu` preset (model only, in the precision a run picks here and in fp32; and fed by
//! the data pipeline with and without the non-rigid augmentation, on the realistic scenes, and
//! the pipeline alone with no step to feed), batch-1 inference latency of
//! both presets, and the same network in PyTorch (scripts/reference_pytorch.py, fp32 and bf16
//! autocast) on the same machine, as ratios. Medians of repeats.

use std::path::PathBuf;
use std::process::Command;

use anyhow::{Context, Result};
use clap::Args;
use handtree_core::write_atomic;
use handtree_data::augment::AugmentMode;
use handtree_model::benchmark::{
    inference_latency, median, ort_inference_latency, pipeline_alone_images_per_second,
    pipeline_images_per_second, train_steps,
};
use handtree_model::config::Preset;
use handtree_model::network::{Heads, TreeNet};
use handtree_model::precision::{CpuFeatures, cpu_model_name};
use handtree_model::{DataConfig, Precision, RunConfig};

use crate::commands::synth::write_synth_split;

use crate::commands::device::DeviceArg;

/// Arguments of `handtree bench`.
#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Repeats per timing (medians are reported).
    #[arg(long, default_value_t = 30)]
    repeats: usize,
    /// libtorch threads (the cpu preset trains with 2).
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// The Python interpreter with torch for the reference timings; default .venv/bin/python
    /// when it exists. `none` skips them.
    #[arg(long)]
    python: Option<String>,
    /// Results folder (bench.json and the networks' structures).
    #[arg(long, default_value = "out/bench")]
    out: PathBuf,
    /// Device.
    #[command(flatten)]
    device: DeviceArg,
}

/// Runs `handtree bench`.
pub fn run(args: BenchArgs) -> Result<()> {
    let device = args.device.device()?;
    handtree_model::set_threads(args.threads);
    std::fs::create_dir_all(&args.out).with_context(|| format!("{}: cannot create", args.out.display()))?;
    let cpu = RunConfig::preset(Preset::Cpu);
    let paper = RunConfig::preset(Preset::Paper);
    let mut results = serde_json::Map::new();
    let say =
        |results: &mut serde_json::Map<String, serde_json::Value>, key: &str, value: f64, text: String| {
            println!("{text}");
            results.insert(key.into(), value.into());
        };
    let features = CpuFeatures::detect();
    let (model_name, cores) = (cpu_model_name(), std::thread::available_parallelism().map_or(0, |n| n.get()));
    println!("CPU: {model_name}, {cores} cores available ({})", features.names().join(", "));
    results.insert(
        "cpu".into(),
        serde_json::json!({ "model": model_name, "cores": cores, "features": features.names() }),
    );
    let (precision, why) = cpu.train.precision.resolve(device);
    let layout = cpu.train.conv_layout.resolve(device).name();
    println!("training precision: {precision} ({why}), convolutions in {layout}");
    results.insert("cpu_train_precision".into(), precision.name().into());
    results.insert("cpu_train_conv_layout".into(), layout.into());
    let mut cpu_fp32 = cpu.clone();
    cpu_fp32.train.precision = Precision::Fp32;
    // Both precisions where they differ, so that the ratio is measured in this run.
    let mut configs = vec![("", &cpu)];
    if precision != Precision::Fp32 {
        configs.push(("_fp32", &cpu_fp32));
    }
    for (suffix, c) in &configs {
        let p = c.train.precision.resolve(device).0;
        // The two steps in alternating blocks, so that a host whose speed drifts (a shared
        // machine's does, by 15 % and more) gives both the same conditions: the median of the
        // blocks' ratios is the constrained loss's cost. Blocks of half the repeats (15 steps
        // by default): blocks of six moved the cost from +4 % to +34 % between runs on the
        // noisy EPYC (docs/training.md).
        let (mut full, mut simple, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
        let block = (args.repeats / 2).max(2);
        for _ in 0..5 {
            let f = train_steps(c, device, block, false);
            let s = train_steps(c, device, block, true);
            ratios.push(median(&f) / median(&s));
            full.extend(f);
            simple.extend(s);
        }
        let (full, simple, cost) = (median(&full), median(&simple), median(&ratios) - 1.0);
        say(
            &mut results,
            &format!("cpu_train_step{suffix}_ms"),
            full,
            format!(
                "cpu preset, training step ({p}, batch {}, full loss): {full:.1} ms = {:.0} images/s",
                c.train.batch,
                c.train.batch as f64 / full * 1e3
            ),
        );
        say(
            &mut results,
            &format!("cpu_train_step_simple{suffix}_ms"),
            simple,
            format!(
                "cpu preset, training step ({p}, squared error only): {simple:.1} ms = {:.0} images/s; \
                 the constrained loss costs {:+.1} % of it (median of 5 alternated blocks)",
                c.train.batch as f64 / simple * 1e3,
                100.0 * cost
            ),
        );
        say(
            &mut results,
            &format!("cpu_train_step_loss_cost{suffix}"),
            cost,
            format!("the constrained loss's cost by block: {ratios:.3?} (full / squared error)"),
        );
    }
    let steps = args.repeats.max(10);
    let fed = pipeline_images_per_second(&cpu, device, steps)?;
    say(
        &mut results,
        "cpu_pipeline_images_per_s",
        fed,
        format!("cpu preset, training fed by the data pipeline: {fed:.0} images/s"),
    );
    let mut aug = cpu.clone();
    aug.augment.mode = AugmentMode::NonRigid;
    let fed_aug = pipeline_images_per_second(&aug, device, steps)?;
    say(
        &mut results,
        "cpu_pipeline_nonrigid_images_per_s",
        fed_aug,
        format!("cpu preset, same with non-rigid augmentation: {fed_aug:.0} images/s"),
    );
    // The realistic scenes (`--scene realistic`) cost the pipeline far more per frame than a
    // hand alone: the two together and each alone say which bounds training.
    let mut scenes = cpu.clone();
    if let DataConfig::Synth { synth, .. } = &mut scenes.data {
        *synth = handtree_data::SynthConfig::realistic();
    }
    let fed_scenes = pipeline_images_per_second(&scenes, device, steps)?;
    say(
        &mut results,
        "cpu_pipeline_scenes_images_per_s",
        fed_scenes,
        format!("cpu preset, training fed by the realistic scenes: {fed_scenes:.0} images/s"),
    );
    for (key, what, c) in [
        ("cpu_pipeline_alone_images_per_s", "hands alone", &cpu),
        ("cpu_pipeline_scenes_alone_images_per_s", "the realistic scenes", &scenes),
    ] {
        let alone = pipeline_alone_images_per_second(c, steps)?;
        say(
            &mut results,
            key,
            alone,
            format!(
                "the data pipeline alone, {what}, {} worker(s), no step to feed: {alone:.0} images/s",
                c.train.workers
            ),
        );
    }
    // The whole pipeline on a folder of NYU-format PNGs (what the field's repos read): frames
    // read, cropped and given the standard augmentation by the workers, then the step.
    let folder = args.out.join("frames");
    if !folder.join("train").join("labels_uvd.txt").is_file() {
        let synth = handtree_data::SynthConfig::default();
        for (split, seed, count) in [("train", 1, PIPELINE_FRAMES), ("test", 2, 32)] {
            write_synth_split(&folder.join(split), &synth, seed, count, &|_| {})?;
        }
    }
    let mut from_folder = cpu.clone();
    from_folder.augment.mode = AugmentMode::Standard;
    from_folder.data = DataConfig::Dataset {
        dataset: handtree_core::Dataset::Synth,
        root: folder.clone(),
        test_subject: None,
        dedup_mm: 0.0,
        unreadable: Default::default(),
    };
    let fed_folder = pipeline_images_per_second(&from_folder, device, steps)?;
    say(
        &mut results,
        "cpu_pipeline_folder_images_per_s",
        fed_folder,
        format!(
            "cpu preset ({precision}), pipeline reading {} NYU-format PNGs, standard augmentation, {} worker(s): {fed_folder:.0} images/s",
            PIPELINE_FRAMES, cpu.train.workers
        ),
    );

    // Batch-1 inference: the default engine's figure is `<preset>_latency_ms` (ONNX Runtime on
    // the CPU where it is installed, as `predict` runs); libtorch's beside it.
    let ort = device == handtree_model::Device::Cpu && handtree_model::onnx_engine::available().is_ok();
    results.insert("inference_engine".into(), if ort { "onnxruntime" } else { "libtorch" }.into());
    for (name, c) in [("cpu", &cpu), ("paper", &paper)] {
        let torch = median(&inference_latency(c, device, args.repeats));
        say(
            &mut results,
            &format!("{name}_latency_libtorch_ms"),
            torch,
            format!(
                "{name} preset, batch-1 inference, libtorch: {torch:.2} ms ({:.0} frames/s)",
                1e3 / torch
            ),
        );
        let ms = if ort {
            let ms = median(&ort_inference_latency(c, args.threads, args.repeats, false, Heads::Pose)?);
            println!(
                "{name} preset, batch-1 inference, ONNX Runtime fp32 ({} threads): {ms:.2} ms ({:.0} frames/s), {:.2}x libtorch",
                args.threads,
                1e3 / ms,
                torch / ms
            );
            // The whole graph (every head) against the inference graph, in this run.
            for (int8, kind) in [(false, "fp32"), (true, "int8")] {
                let pose = median(&ort_inference_latency(c, args.threads, args.repeats, int8, Heads::Pose)?);
                let whole = median(&ort_inference_latency(c, args.threads, args.repeats, int8, Heads::All)?);
                say(
                    &mut results,
                    &format!("{name}_latency_whole_graph_{kind}_ms"),
                    whole,
                    format!(
                        "{name} preset, ONNX Runtime {kind}: whole graph {whole:.2} ms, inference graph {pose:.2} ms ({:.2}x)",
                        whole / pose
                    ),
                );
            }
            let int8 = median(&ort_inference_latency(c, args.threads, args.repeats, true, Heads::Pose)?);
            say(
                &mut results,
                &format!("{name}_latency_int8_ms"),
                int8,
                format!(
                    "{name} preset, batch-1 inference, ONNX Runtime int8: {int8:.2} ms ({:.0} frames/s), {:.2}x libtorch",
                    1e3 / int8,
                    torch / int8
                ),
            );
            ms
        } else {
            torch
        };
        results.insert(format!("{name}_latency_ms"), ms.into());
    }
    if ort {
        // The same with another process's work on one core (a spinning thread here).
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let busy = {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let mut x = 0u64;
                while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                    x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                }
            })
        };
        for threads in [1, args.threads] {
            let ms = median(&ort_inference_latency(&paper, threads, args.repeats, false, Heads::Pose)?);
            say(
                &mut results,
                &format!("paper_latency_busy_core_{threads}_threads_ms"),
                ms,
                format!("paper preset, ONNX Runtime fp32, one core busy, {threads} thread(s): {ms:.2} ms"),
            );
        }
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        let _ = busy.join();
    }

    let python = match args.python.as_deref() {
        Some("none") => None,
        Some(p) => Some(p.to_string()),
        None => std::path::Path::new(".venv/bin/python").is_file().then(|| ".venv/bin/python".to_string()),
    };
    if let Some(python) = python {
        let threads = args.threads;
        let reference = |structure: &std::path::Path, batch: usize, extra: &[&str]| {
            let mut a: Vec<String> = vec![
                "--structure".into(),
                structure.to_string_lossy().into_owned(),
                "--batch".into(),
                batch.to_string(),
                "--repeats".into(),
                args.repeats.to_string(),
            ];
            a.extend(extra.iter().map(|s| s.to_string()));
            run_script(&python, "scripts/reference_pytorch.py", &a, threads)
        };
        for (name, c) in [("cpu", &cpu), ("paper", &paper)] {
            let vs = tch_free_structure(c)?;
            let path = args.out.join(format!("{name}.json"));
            write_atomic(&path, vs.as_bytes())?;
            let batch = if name == "cpu" { c.train.batch } else { 1 };
            let r = reference(&path, batch, &[])?;
            if name == "cpu" {
                // handtree's step timed again right after each PyTorch recipe, and each ratio
                // taken against that: a shared host's speed drifts by 15 % and more between
                // measurements minutes apart. Each recipe runs STEP_ROUNDS rounds of the pair
                // (PyTorch, then handtree), and the figures are the rounds' medians: one
                // round's ratio moved from 1.04x to 1.61x between two runs of the same code.
                let beside = || median(&train_steps(&cpu, device, (args.repeats / 2).max(5), true));
                let mut recipes = Vec::new();
                let mut recipe = |results: &mut serde_json::Map<String, serde_json::Value>,
                                  key: &str,
                                  name: &'static str,
                                  first: serde_json::Value,
                                  flags: &[&str]|
                 -> Result<()> {
                    let (mut theirs, mut ours, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
                    let mut r = first.clone();
                    for round in 0..STEP_ROUNDS {
                        if round > 0 {
                            let mut extra = flags.to_vec();
                            if !extra.contains(&"--skip-latency") {
                                extra.push("--skip-latency");
                            }
                            r = reference(&path, batch, &extra)?;
                        }
                        let t = r["train_step_ms"].as_f64().unwrap_or(f64::NAN);
                        let o = beside();
                        theirs.push(t);
                        ours.push(o);
                        ratios.push(t / o);
                    }
                    let (t, o, ratio) = (median(&theirs), median(&ours), median(&ratios));
                    results.insert(format!("{key}_handtree_beside_ms"), o.into());
                    results.insert(
                        format!("{key}_rounds"),
                        serde_json::json!({ "pytorch_ms": theirs, "handtree_ms": ours, "ratio": ratios }),
                    );
                    let each: Vec<String> = ratios.iter().map(|x| format!("{x:.2}x")).collect();
                    say(
                        results,
                        key,
                        t,
                        format!(
                            "PyTorch {} {name}, cpu preset training step (squared error): {t:.1} ms; handtree ({precision}) beside it {o:.1} ms, {ratio:.2}x as fast (median of {STEP_ROUNDS} alternated rounds: {})",
                            first["torch"],
                            each.join(", ")
                        ),
                    );
                    recipes.push((name, t, o, ratio));
                    Ok(())
                };
                recipe(&mut results, "pytorch_cpu_train_step_ms", "fp32 NCHW", r.clone(), &[])?;
                // PyTorch's best recipe on this CPU: the fastest of fp32 in NCHW, fp32 in
                // channels_last and, where the CPU computes bf16, autocast with channels_last.
                let flags = ["--channels-last", "--skip-latency"];
                let r = reference(&path, batch, &flags)?;
                recipe(
                    &mut results,
                    "pytorch_cpu_train_step_channels_last_ms",
                    "fp32 channels_last",
                    r,
                    &flags,
                )?;
                if precision.is_bf16() {
                    let flags = ["--precision", "bf16", "--skip-latency"];
                    let r = reference(&path, batch, &flags)?;
                    recipe(
                        &mut results,
                        "pytorch_cpu_train_step_bf16_ms",
                        "bf16 autocast + channels_last",
                        r,
                        &flags,
                    )?;
                }
                let (best, t, ours, ratio) = recipes
                    .iter()
                    .copied()
                    .filter(|(_, t, ..)| t.is_finite())
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .unwrap_or(("none", f64::NAN, f64::NAN, f64::NAN));
                results.insert("pytorch_best_train_step_handtree_beside_ms".into(), ours.into());
                say(
                    &mut results,
                    "pytorch_best_train_step_ms",
                    t,
                    format!(
                        "PyTorch's best recipe on this CPU ({best}, of {}): {t:.1} ms; handtree ({precision}) is {:.2}x as fast",
                        recipes.iter().map(|(n, ..)| *n).collect::<Vec<_>>().join(", "),
                        ratio
                    ),
                );
                results.insert("pytorch_best_train_step_ratio".into(), ratio.into());
                let mut a: Vec<String> = vec![
                    "--root".into(),
                    folder.join("train").to_string_lossy().into_owned(),
                    "--structure".into(),
                    path.to_string_lossy().into_owned(),
                    "--steps".into(),
                    steps.to_string(),
                ];
                if precision.is_bf16() {
                    a.extend(["--precision".into(), "bf16".into()]);
                }
                match run_script(&python, "scripts/reference_pipeline.py", &a, threads) {
                    Ok(r) => {
                        let t = r["images_per_s"].as_f64().unwrap_or(f64::NAN);
                        say(
                            &mut results,
                            "pytorch_pipeline_images_per_s",
                            t,
                            format!(
                                "PyTorch ({precision}), DataLoader with 2 workers on the same PNGs, numpy crop and augmentation: {t:.0} images/s; handtree's pipeline is {:.2}x as fast",
                                fed_folder / t
                            ),
                        );
                    }
                    Err(e) => println!("PyTorch pipeline reference skipped: {e:#}"),
                }
            }
            // handtree's latencies timed again right after PyTorch's, the ratios taken against
            // those (as the training step's above).
            let l = r["latency_ms"].as_f64().unwrap_or(f64::NAN);
            let (ours, int8) = if ort {
                let fp32 = median(&ort_inference_latency(c, args.threads, args.repeats, false, Heads::Pose)?);
                let int8 = median(&ort_inference_latency(c, args.threads, args.repeats, true, Heads::Pose)?);
                results.insert(format!("pytorch_{name}_latency_int8_beside_ms"), int8.into());
                (fp32, Some(int8))
            } else {
                (median(&inference_latency(c, device, args.repeats)), None)
            };
            results.insert(format!("pytorch_{name}_latency_handtree_beside_ms"), ours.into());
            say(
                &mut results,
                &format!("pytorch_{name}_latency_ms"),
                l,
                format!(
                    "PyTorch fp32, {name} preset batch-1 inference: {l:.2} ms; handtree's default engine beside it {ours:.2} ms, {:.2}x as fast{}",
                    l / ours,
                    int8.map(|i| format!(", its int8 {i:.2} ms, {:.2}x", l / i)).unwrap_or_default()
                ),
            );
        }
    }
    let path = args.out.join("bench.json");
    write_atomic(&path, serde_json::to_string_pretty(&results)?.as_bytes())?;
    println!("wrote {}", path.display());
    Ok(())
}

/// Training frames of the whole-pipeline comparison.
const PIPELINE_FRAMES: usize = 1000;

/// Runs the Python reference `script` with `args` and `--threads`; the JSON of its last line.
fn run_script(python: &str, script: &str, args: &[String], threads: usize) -> Result<serde_json::Value> {
    let o = Command::new(python)
        .arg(script)
        .args(args)
        .args(["--threads", &threads.to_string()])
        .output()
        .with_context(|| format!("running {python} {script}"))?;
    if !o.status.success() {
        anyhow::bail!("{script} failed: {}", String::from_utf8_lossy(&o.stderr));
    }
    Ok(serde_json::from_slice(o.stdout.split(|&b| b == b'\n').rfind(|l| !l.is_empty()).unwrap_or(&[]))?)
}

/// Rounds of PyTorch's step and handtree's beside it, per PyTorch recipe ([`run`]).
const STEP_ROUNDS: usize = 3;

/// The network's structure as JSON, for the reference script.
fn tch_free_structure(c: &RunConfig) -> Result<String> {
    let vs = handtree_model::benchmark::var_store();
    let net = TreeNet::new(&vs.root(), &c.model).map_err(anyhow::Error::msg)?;
    Ok(serde_json::to_string_pretty(&net.describe())?)
}
