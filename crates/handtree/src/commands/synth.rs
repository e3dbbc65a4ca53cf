//! `handtree synth`: synthetic hands written to disk, a training split and a fixed test split,
//! with a contact sheet to look at: in NYU's file format with the canonical 21 joints (the
//! default), or in a public dataset's exact folder layout, file formats, joints and camera
//! (`--layout nyu|icvl|msra|hands2017`), for `train --dataset`, `test` and `crossval`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use handtree_core::{Crop, CropSpec, CropTransform, Dataset, palm_centre, write_atomic};
use handtree_data::synth::layouts;
use handtree_data::synth::pose_sampler::ViewRange;
use handtree_data::synth::writer::{SplitSummary, write_split};
use handtree_data::synth::{Motion, SynthConfig, Synthesizer, TEST_STREAM_SALT};
use handtree_eval::PoseTable;
use handtree_eval::overlay::{contact_sheet, crop_with_skeleton, png_bytes};
use indicatif::{ProgressBar, ProgressStyle};

/// Arguments of `handtree synth`.
#[derive(Args, Debug)]
pub struct SynthArgs {
    /// Training frames to render.
    #[arg(long, default_value_t = 1000)]
    count: usize,
    /// Frames of the fixed test split (drawn from a stream of their own, whatever --count is).
    #[arg(long, default_value_t = 200)]
    test: usize,
    /// Output folder: train/ and test/ in NYU's format, contact_sheet.png, synth.json.
    #[arg(long, default_value = "out/synth")]
    out: PathBuf,
    /// Seed of the whole dataset.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Viewpoints: `around` (near the palm-facing view) or `sphere` (every viewpoint).
    #[arg(long, default_value = "around", value_parser = ["around", "sphere"])]
    view: String,
    /// What the camera sees: `hand-only` (the hand and a forearm stub on no background, right
    /// hands, the views chosen by --view) or `realistic` (a right hand with its whole arm, a body,
    /// walls, tables, objects and a second hand around it, in the views of use; left hands with
    /// `--set 'chirality="both"'`).
    #[arg(long, value_enum, default_value_t = SceneChoice::HandOnly)]
    scene: SceneChoice,
    /// Depth cameras as models: `kinect_v1` (structured light, NYU's camera), `time_of_flight`
    /// (Azure Kinect class), `coded_light` (RealSense SR300/SR305, HANDS2017's camera, 1/8 mm
    /// units), `active_stereo` (RealSense D4xx). Several: one drawn per frame. Each frame takes the
    /// model's error pattern; the camera is the model's own with --camera-files, else the
    /// layout's (NYU's for `synth`). Default: the Kinect-like effects of earlier versions.
    #[arg(long, num_args = 1.., conflicts_with = "exact")]
    sensor: Vec<handtree_data::SensorModel>,
    /// Write each split as the one --sensor's software exports frames: 16-bit grey PNGs
    /// `depth_<n>.png` in its raw depth unit (1/8 mm for coded_light), with `camera.toml`
    /// (intrinsics, size, depth_scale_mm) for `predict --camera` and `live --camera`, and the
    /// labels in `labels_uvd.txt`.
    #[arg(long, conflicts_with = "layout")]
    camera_files: bool,
    /// Render the exact z-buffer, without sensor noise and dropouts.
    #[arg(long)]
    exact: bool,
    /// Any setting of the distribution, as `KEY=VALUE` with KEY a dotted path of synth.json's
    /// `config` (`--set scene.body=1 --set scene.object_in_front=1`); applied last, validated.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Folder layout: `synth` (NYU's files, 21 canonical joints, one kinect), or a dataset's own
    /// (`nyu`: train/ and test/ with three kinects and 36 joints; `icvl`: Training/ and
    /// Testing/; `msra`: P0.. subject folders, --count frames over --subjects, no --test;
    /// `hands2017`: training/ and frame/, 21 joints in xyz mm, 16-bit PNGs).
    #[arg(long, default_value = "synth")]
    layout: Dataset,
    /// MSRA: subjects to write (1-9).
    #[arg(long, default_value_t = 9)]
    subjects: usize,
    /// One hand moving smoothly instead of independent hands: each split is a sequence (a new
    /// pose, view and position every --keyframe-every frames, interpolated in between), to
    /// replay as a live source (`handtree live --source DIR/test`) and score.
    #[arg(long)]
    sequence: bool,
    /// With --sequence: frames from one key pose to the next (45: 1.5 s at 30 frames/s).
    #[arg(long, default_value_t = 45, requires = "sequence")]
    keyframe_every: usize,
    /// With --sequence: also write each split as an OpenNI2 recording (`train.oni`,
    /// `test.oni` beside the folders; 30 frames/s), which `handtree live --source` and
    /// OpenNI2's own tools play as a camera.
    #[arg(long, requires = "sequence")]
    oni: bool,
}

/// The synthetic distributions by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SceneChoice {
    /// The hand alone ([`SynthConfig::default`]).
    HandOnly,
    /// Scenes as a depth camera sees them ([`SynthConfig::realistic`]).
    Realistic,
}

impl SceneChoice {
    /// The distribution.
    pub fn config(self) -> SynthConfig {
        match self {
            SceneChoice::HandOnly => SynthConfig::default(),
            SceneChoice::Realistic => SynthConfig::realistic(),
        }
    }
}

/// The distribution `args` ask for.
fn config(args: &SynthArgs) -> Result<SynthConfig> {
    let mut c = args.scene.config();
    if args.view == "sphere" {
        c.view = ViewRange::Sphere;
    }
    if args.exact {
        c.sensor = handtree_data::synth::render::SensorEffects::NONE;
    }
    match args.sensor.as_slice() {
        [] => {}
        [one] => c = c.with_sensor(*one),
        several => c.sensor_models = several.to_vec(),
    }
    if args.sequence {
        c.motion = Motion::Sequence { keyframe_every: args.keyframe_every.max(1) };
    }
    if !args.sets.is_empty() {
        c = handtree_data::overrides::with_overrides(&c, &args.sets).map_err(anyhow::Error::msg)?;
    }
    c.validate().map_err(|e| anyhow::anyhow!("the synthetic distribution: {e}"))?;
    Ok(c)
}

/// Runs `handtree synth`.
pub fn run(args: SynthArgs) -> Result<()> {
    if args.count == 0 && args.test == 0 {
        bail!("nothing to render: --count and --test are both 0");
    }
    let base = config(&args)?;
    let camera_unit = match (args.camera_files, args.sensor.as_slice()) {
        (false, _) => None,
        (true, [one]) => Some(one.depth_unit_mm()),
        (true, _) => bail!("--camera-files writes one camera's files: give one --sensor"),
    };
    // A camera's files are seen through its own camera; a layout's through the dataset's, which
    // a setting of the camera or the frame size would not change: refused, not ignored.
    if camera_unit.is_none() {
        let sets_camera = |set: &&String| {
            handtree_data::overrides::set_key(set)
                .is_some_and(|k| k == "camera" || k.starts_with("camera.") || k == "width" || k == "height")
        };
        if let Some(set) = args.sets.iter().find(sets_camera) {
            bail!(
                "--set {set}: the {} layout's frames are seen through {}'s camera and size; a camera of its own: --sensor NAME --camera-files",
                args.layout,
                if args.layout == Dataset::Synth { Dataset::Nyu } else { args.layout }
            );
        }
    }
    let config = if camera_unit.is_some() { base.clone() } else { layouts::config_for(args.layout, &base) };
    std::fs::create_dir_all(&args.out).with_context(|| format!("{}: cannot create", args.out.display()))?;
    let json = serde_json::to_string_pretty(
        &serde_json::json!({ "seed": args.seed, "layout": args.layout, "config": config }),
    )?;
    write_atomic(&args.out.join("synth.json"), json.as_bytes())
        .with_context(|| format!("{}: cannot write synth.json", args.out.display()))?;
    if args.layout != Dataset::Synth {
        let start = Instant::now();
        match args.layout {
            Dataset::Nyu => layouts::write_nyu(&args.out, &base, args.seed, args.count, args.test)?,
            Dataset::Icvl => layouts::write_icvl(&args.out, &base, args.seed, args.count, args.test)?,
            Dataset::Msra => layouts::write_msra(&args.out, &base, args.seed, args.subjects, args.count)?,
            Dataset::Hands2017 => {
                layouts::write_hands2017(&args.out, &base, args.seed, args.count, args.test)?
            }
            Dataset::Synth => unreachable!("handled below"),
        }
        write_contact_sheet(&config, args.seed, 36, &args.out.join("contact_sheet.png"))?;
        println!(
            "wrote {} in {}'s layout ({} joints, its camera) in {:.1} s",
            args.out.display(),
            args.layout,
            args.layout.label_layout().len(),
            start.elapsed().as_secs_f64()
        );
        return Ok(());
    }
    let splits = [("train", args.seed, args.count), ("test", args.seed ^ TEST_STREAM_SALT, args.test)];
    for (name, seed, count) in splits {
        if count == 0 {
            continue;
        }
        let dir = args.out.join(name);
        let bar = ProgressBar::new(count as u64).with_style(
            ProgressStyle::with_template("{prefix:>5} [{bar:40}] {pos}/{len} frames, {per_sec}, eta {eta}")
                .expect("valid template")
                .progress_chars("=> "),
        );
        bar.set_prefix(name);
        let start = Instant::now();
        let progress = |n: usize| bar.set_position(n as u64);
        let summary = match camera_unit {
            Some(unit) => {
                let s = handtree_data::synth::writer::write_camera_split(
                    &dir, &config, unit, seed, count, &progress,
                )?;
                write_uvd_labels(&dir, &s)?;
                s
            }
            None => write_synth_split(&dir, &config, seed, count, &progress)?,
        };
        bar.finish();
        let secs = start.elapsed().as_secs_f64();
        println!(
            "{name}: {count} frames in {secs:.2} s ({:.0} frames/s rendered, encoded and written), \
             {:.1} % of joints self-occluded",
            count as f64 / secs,
            100.0 * summary.occluded_fraction
        );
        if args.oni {
            let path = args.out.join(format!("{name}.oni"));
            write_oni(&dir, count, &path)?;
            println!("{name}: wrote {} (OpenNI2, 640x480 depth in mm, 30 frames/s)", path.display());
        }
    }
    if let Some(unit) = camera_unit {
        let sensor = handtree_data::Sensor {
            fx: config.camera.fx,
            fy: config.camera.fy,
            cx: config.camera.cx,
            cy: config.camera.cy,
            width: config.width,
            height: config.height,
            depth_scale_mm: unit,
        };
        let toml = toml_text(&sensor)?;
        write_atomic(&args.out.join("camera.toml"), toml.as_bytes())?;
    }
    let sheet = args.out.join("contact_sheet.png");
    write_contact_sheet(&config, args.seed, 36, &sheet)?;
    let mut wrote: Vec<String> =
        splits.iter().filter(|(_, _, n)| *n > 0).map(|(name, _, _)| format!("{name}/")).collect();
    if camera_unit.is_some() {
        wrote.push("camera.toml".into());
    }
    println!("wrote {} ({}, contact_sheet.png, synth.json)", args.out.display(), wrote.join(", "));
    Ok(())
}

/// The `count` frames of a split folder `dir`, in order, as an OpenNI2 recording at `path`.
fn write_oni(dir: &Path, count: usize, path: &Path) -> Result<()> {
    let sensor = handtree_data::Sensor::of_dataset(Dataset::Synth);
    let mut w = handtree_data::oni::OniWriter::create(path, &sensor, 30)?;
    for k in 0..count {
        w.push(&handtree_data::nyu::read_depth(&dir.join(handtree_data::nyu::depth_file_name(0, k)))?)?;
    }
    w.finish()?;
    Ok(())
}

/// Renders frames `0..count` of stream `seed` into `dir` in NYU's format (`depth_1_*.png`,
/// `joint_data.mat`) with the labels also as `labels_uvd.txt` (21 joints, u v d per line).
pub fn write_synth_split(
    dir: &Path,
    config: &SynthConfig,
    seed: u64,
    count: usize,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<SplitSummary> {
    let summary = write_split(dir, config, seed, count, progress)?;
    write_uvd_labels(dir, &summary)?;
    Ok(summary)
}

/// A camera file's text.
fn toml_text(sensor: &handtree_data::Sensor) -> Result<String> {
    let mut text = String::from(
        "# The camera of these frames (handtree synth --camera-files): pixels, and mm per raw unit.\n",
    );
    text.push_str(&sensor.to_toml());
    Ok(text)
}

/// `labels_uvd.txt` of a written split: 21 canonical joints, u v d per line.
fn write_uvd_labels(dir: &Path, summary: &SplitSummary) -> Result<()> {
    let uvd: Vec<[f64; 3]> = summary.samples.iter().flat_map(|s| s.uvd).collect();
    let labels = dir.join("labels_uvd.txt");
    PoseTable::new(21, uvd).write(&labels).with_context(|| format!("{}: cannot write", labels.display()))?;
    Ok(())
}

/// Renders the first `n` training hands, crops each around its palm centre (the centroid of the
/// palm joints, as training crops are) and draws its
/// skeleton, in a grid.
pub fn write_contact_sheet(config: &SynthConfig, seed: u64, n: usize, path: &Path) -> Result<()> {
    let mut synth = Synthesizer::new(config.clone());
    let dataset = Dataset::Synth;
    let spec = CropSpec { cube_mm: dataset.default_cube_mm(), size: 128 };
    let mut tiles = Vec::with_capacity(n);
    for i in 0..n {
        let sample = synth.generate(seed, i as u64);
        let t = CropTransform::new(config.camera, palm_centre(&sample.joints), spec)?;
        let crop = Crop::new(synth.depth(), t);
        let hidden = sample.visible.iter().filter(|v| !**v).count();
        let img = crop_with_skeleton(
            &crop,
            &sample.joints,
            dataset.eval_layout(),
            2,
            &format!("#{i}  {hidden} hidden"),
        );
        tiles.push(img);
    }
    let sheet = contact_sheet(&tiles, 6);
    write_atomic(path, &png_bytes(&sheet)).with_context(|| format!("{}: cannot write", path.display()))
}
