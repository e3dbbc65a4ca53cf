//! A run folder and the one checkpoint type: what `handtree train` writes and every other verb
//! reads. Files: `config.toml` (the resolved configuration), `palm_template.json`,
//! `centre.safetensors` + `centre.json` (the centre network and its measured errors),
//! `model_int8.onnx`, `centre_int8.onnx` and `centre_fine_int8.onnx` (the int8 graphs, written
//! the first time the int8 engine runs),
//! `checkpoint.safetensors` (weights, momentum, step, seconds, and the weights' running mean
//! where `train.average_from` asks for it), `model.safetensors` (final
//! weights, PyTorch names), `metrics.jsonl`, `report/`. Every file is written atomically. A
//! folder that is shipped (the repository's `models/`) adds `SHA256SUMS` (`sha256sum`'s
//! format), checked before it is used.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use handtree_data::CentreErrorStats;
use tch::Tensor;

use crate::error::{TrainError, run_err};
use crate::weight_average::WeightAverage;

/// Files of a run directory.
#[derive(Debug, Clone)]
pub struct RunDir {
    /// The folder.
    pub dir: PathBuf,
}

impl RunDir {
    /// The run in `dir`.
    pub fn new(dir: &Path) -> Self {
        Self { dir: dir.to_path_buf() }
    }
    /// The resolved configuration.
    pub fn config(&self) -> PathBuf {
        self.dir.join("config.toml")
    }
    /// The last checkpoint (weights, momentum, step).
    pub fn checkpoint(&self) -> PathBuf {
        self.dir.join("checkpoint.safetensors")
    }
    /// The final weights (PyTorch names, no optimiser state).
    pub fn model(&self) -> PathBuf {
        self.dir.join("model.safetensors")
    }
    /// The int8 ONNX graph of the final weights (written by the int8 inference engine).
    pub fn model_int8(&self) -> PathBuf {
        self.dir.join("model_int8.onnx")
    }
    /// The centre network's weights.
    pub fn centre_net(&self) -> PathBuf {
        self.dir.join("centre.safetensors")
    }
    /// The int8 ONNX graph of the centre network's coarse pass (written by the int8 engine).
    pub fn centre_int8(&self) -> PathBuf {
        self.dir.join("centre_int8.onnx")
    }
    /// The int8 ONNX graph of the centre network's fine pass (written by the int8 engine).
    pub fn centre_fine_int8(&self) -> PathBuf {
        self.dir.join("centre_fine_int8.onnx")
    }
    /// The centre network's report: its errors and the offsets the training crops are jittered by.
    pub fn centre_report(&self) -> PathBuf {
        self.dir.join("centre.json")
    }
    /// The metrics log, one JSON object per line.
    pub fn metrics(&self) -> PathBuf {
        self.dir.join("metrics.jsonl")
    }
    /// The palm template the quaternions are relative to.
    pub fn template(&self) -> PathBuf {
        self.dir.join("palm_template.json")
    }
    /// The checksums of a shipped folder's files, as `sha256sum` writes them.
    pub fn checksums(&self) -> PathBuf {
        self.dir.join("SHA256SUMS")
    }

    /// Checks every file `SHA256SUMS` lists: present, and of the listed SHA-256. The error
    /// names the first file missing or changed (or the checksums file, missing or malformed).
    pub fn verify_checksums(&self) -> Result<(), TrainError> {
        use sha2::Digest;
        let sums = self.checksums();
        let text =
            std::fs::read_to_string(&sums).map_err(|e| run_err(&sums, format!("cannot read ({e})")))?;
        let mut files = 0;
        for (i, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
            let (hash, name) = line
                .split_once("  ")
                .filter(|(h, n)| h.len() == 64 && !n.is_empty() && !n.contains(".."))
                .ok_or_else(|| run_err(&sums, format!("line {}: not `SHA256  FILE`", i + 1)))?;
            let path = self.dir.join(name.trim_start_matches('*'));
            let bytes =
                std::fs::read(&path).map_err(|e| run_err(&path, format!("missing or unreadable ({e})")))?;
            let found: String = sha2::Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect();
            if !found.eq_ignore_ascii_case(hash) {
                return Err(run_err(&path, "corrupt: its SHA-256 is not the one in SHA256SUMS"));
            }
            files += 1;
        }
        if files == 0 {
            return Err(run_err(&sums, "lists no files"));
        }
        Ok(())
    }
    /// The validation points of the metrics log, in order (none if there is no log yet; a line
    /// that does not parse, as one cut by a kill, is skipped).
    pub fn metrics_points(&self) -> Vec<MetricsPoint> {
        std::fs::read_to_string(self.metrics())
            .map(|text| text.lines().filter_map(MetricsPoint::parse).collect())
            .unwrap_or_default()
    }
    /// The centre report, if the run has one.
    pub fn read_centre_report(&self) -> Result<Option<CentreReport>, TrainError> {
        let path = self.centre_report();
        if !path.is_file() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&path).map_err(|e| run_err(&path, e))?;
        serde_json::from_str(&text).map(Some).map_err(|e| run_err(&path, e))
    }
}

/// The fields of a metrics-log line that its readers use (the loss terms are in the log too).
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
pub struct MetricsPoint {
    /// Steps done.
    pub step: usize,
    /// Training images seen.
    pub images: usize,
    /// Training seconds so far, over all sessions of the run (the centre stage included).
    pub seconds: f64,
    /// Held-out mean 3D error (mm), on the run's test-time centres; `None` if not finite.
    pub val_mean_mm: Option<f64>,
}

impl MetricsPoint {
    pub(crate) fn parse(line: &str) -> Option<Self> {
        serde_json::from_str(line).ok()
    }
}

/// What stage 1 (the centre network) measured, kept in `centre.json`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CentreReport {
    /// What the centre network was made for (centre config, data, seed): a run whose key
    /// matches keeps it.
    #[serde(default)]
    pub key: String,
    /// Seconds stage 1 took.
    pub seconds: f64,
    /// Whether test-time centres are refined by the network (false: the estimate alone).
    pub refined: bool,
    /// Error of the unrefined depth estimate on the calibration frames.
    pub estimate_error: Option<CentreErrorStats>,
    /// Error of the candidate the hand score chose on the calibration frames, where the centre
    /// network scores candidates (`centre.score`), before any pass refines it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub chosen_error: Option<CentreErrorStats>,
    /// Error of the coarse pass alone on the calibration frames, where a fine pass follows it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coarse_error: Option<CentreErrorStats>,
    /// Error of the test-time centre (refined, if `refined`) on the calibration frames.
    pub calibration_error: Option<CentreErrorStats>,
    /// Error of the test-time centre on the held-out frames (written after the held-out set is
    /// built).
    pub held_out_error: Option<CentreErrorStats>,
    /// The measured (test-time centre - palm centre) offsets on the calibration frames (mm):
    /// the jitter of the pose network's training crops.
    pub residuals_mm: Vec<[f64; 3]>,
}

/// A training checkpoint: weights (`model.` names), SGD momentum (`sgd.` names), the step and
/// the training seconds so far, and the weights' running mean where the run averages them
/// (`avg.` names and `meta.averaged`; `train.average_from`). The one type written and read for
/// `--resume`.
pub struct Checkpoint {
    /// Steps done.
    pub step: usize,
    /// Training seconds so far (all sessions, the centre stage included).
    pub seconds: f64,
    /// Parameters by name.
    pub params: Vec<(String, Tensor)>,
    /// Momentum buffers by parameter name.
    pub momentum: Vec<(String, Tensor)>,
    /// Processes that trained the run (data parallelism; 1 in checkpoints from before it).
    pub world_size: usize,
    /// The weights' running mean so far (none before `train.average_from`, or without it).
    pub average: Option<WeightAverage>,
}

impl Checkpoint {
    /// Writes the checkpoint atomically.
    pub fn write(&self, path: &Path) -> Result<(), TrainError> {
        let mut tensors: Vec<(String, Tensor)> =
            self.params.iter().map(|(n, t)| (format!("model.{n}"), t.shallow_clone())).collect();
        tensors.extend(self.momentum.iter().map(|(n, t)| (format!("sgd.{n}"), t.shallow_clone())));
        tensors.push(("meta.step".into(), Tensor::from_slice(&[self.step as f64])));
        tensors.push(("meta.seconds".into(), Tensor::from_slice(&[self.seconds])));
        tensors.push(("meta.world_size".into(), Tensor::from_slice(&[self.world_size as f64])));
        if let Some(avg) = self.average.as_ref().filter(|a| a.count > 0) {
            tensors.extend(avg.mean.iter().map(|(n, t)| (format!("avg.{n}"), t.shallow_clone())));
            tensors.push(("meta.averaged".into(), Tensor::from_slice(&[avg.count as f64])));
        }
        write_tensors_atomic(path, &tensors)
    }

    /// The steps done and the training seconds so far of the checkpoint at `path`, without
    /// its tensors' names (what `train --resume` needs before it builds the network).
    pub fn progress(path: &Path) -> Result<(usize, f64), TrainError> {
        let tensors = Tensor::read_safetensors(path).map_err(|e| run_err(path, e))?;
        let meta = |k: &str| {
            tensors
                .iter()
                .find(|(n, _)| n == k)
                .map(|(_, t)| t.double_value(&[0]))
                .ok_or_else(|| run_err(path, format!("no tensor {k}")))
        };
        Ok((meta("meta.step")? as usize, meta("meta.seconds")?))
    }

    /// The weights alone of the checkpoint at `path` (`model.` names, the prefix dropped), sorted
    /// by name as [`crate::model::Model::named_params`] lists them.
    pub fn weights(path: &Path) -> Result<Vec<(String, Tensor)>, TrainError> {
        let mut weights: Vec<(String, Tensor)> = Tensor::read_safetensors(path)
            .map_err(|e| run_err(path, e))?
            .into_iter()
            .filter_map(|(n, t)| n.strip_prefix("model.").map(|n| (n.to_string(), t)))
            .collect();
        if weights.is_empty() {
            return Err(run_err(path, "holds no weights (model.* tensors): not a checkpoint"));
        }
        weights.sort_by(|a, b| a.0.cmp(&b.0));
        Ok(weights)
    }

    /// Reads a checkpoint; `names` are the parameters expected (in order).
    pub fn read(path: &Path, names: &[String]) -> Result<Self, TrainError> {
        let mut tensors: HashMap<String, Tensor> =
            Tensor::read_safetensors(path).map_err(|e| run_err(path, e))?.into_iter().collect();
        let mut take = |k: String| tensors.remove(&k).ok_or_else(|| run_err(path, format!("no tensor {k}")));
        let params = names
            .iter()
            .map(|n| Ok((n.clone(), take(format!("model.{n}"))?)))
            .collect::<Result<_, TrainError>>()?;
        let momentum = names
            .iter()
            .map(|n| Ok((n.clone(), take(format!("sgd.{n}"))?)))
            .collect::<Result<_, TrainError>>()?;
        let step = take("meta.step".into())?.double_value(&[0]) as usize;
        let seconds = take("meta.seconds".into())?.double_value(&[0]);
        let world_size = take("meta.world_size".into()).map_or(1, |t| t.double_value(&[0]) as usize);
        let average = match take("meta.averaged".into()) {
            Err(_) => None,
            Ok(count) => Some(WeightAverage {
                count: count.double_value(&[0]) as usize,
                mean: names
                    .iter()
                    .map(|n| Ok((n.clone(), take(format!("avg.{n}"))?)))
                    .collect::<Result<_, TrainError>>()?,
            }),
        };
        Ok(Self { step, seconds, params, momentum, world_size, average })
    }
}

/// Writes named tensors as safetensors, atomically (temp file + rename). Tensors laid out
/// otherwise (a bf16 run's channels_last conv weights) are written in the standard row-major
/// layout, which is what the file format stores.
pub fn write_tensors_atomic(path: &Path, tensors: &[(String, Tensor)]) -> Result<(), TrainError> {
    let tmp = handtree_core::temp_sibling(path);
    let dense: Vec<(&str, Tensor)> = tensors.iter().map(|(n, t)| (n.as_str(), t.contiguous())).collect();
    // Written, flushed to the disk, then renamed over the old file: a kill or a full disk at any
    // moment leaves the previous file whole. A failed write's partial file is removed (on a
    // full disk it would hold the space the next attempt needs), and the error names the file.
    let written = Tensor::write_safetensors(&dense, &tmp)
        .map_err(|e| e.to_string())
        .and_then(|()| std::fs::File::open(&tmp).and_then(|f| f.sync_all()).map_err(|e| e.to_string()))
        .and_then(|()| std::fs::rename(&tmp, path).map_err(|e| e.to_string()));
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(run_err(path, format!("cannot write ({e}); the previous file, if any, is intact")));
    }
    Ok(())
}
