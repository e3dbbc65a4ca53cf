//! Inference through ONNX Runtime: the pose network exported by [`TreeNet::onnx_graph`] and run
//! by ONNX Runtime's CPU provider, which runs this tree about twice as fast as libtorch at
//! batch 1 with the same fp32 arithmetic. The library is loaded at run time (the `ort` crate's
//! `load-dynamic`): `ORT_DYLIB_PATH`, or the PyPI wheel `scripts/setup-torch.sh` installs beside
//! torch. Without it, inference stays on libtorch ([`available`] says why).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::TensorRef;
use tch::{Kind, Tensor};

use crate::network::{Heads, Outputs, PARTS, TreeNet};
use crate::onnx::{GraphBuilder, Mode, Range};

/// Why ONNX Runtime cannot be used here.
#[derive(Debug, Clone, thiserror::Error)]
pub enum EngineError {
    /// No library found.
    #[error(
        "ONNX Runtime not found (set ORT_DYLIB_PATH, or run scripts/setup-torch.sh, which installs PyPI's onnxruntime into .venv)"
    )]
    NotFound,
    /// The library or a session failed.
    #[error("ONNX Runtime: {0}")]
    Runtime(String),
}

fn runtime(e: impl std::fmt::Display) -> EngineError {
    EngineError::Runtime(e.to_string())
}

/// The ONNX Runtime library: `ORT_DYLIB_PATH`, else `libonnxruntime.so*` of the onnxruntime
/// wheel beside the torch wheel this binary links (site-packages/onnxruntime/capi).
pub fn library_path() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        return Some(PathBuf::from(p));
    }
    let torch_lib = Path::new(option_env!("HANDTREE_LIBTORCH_LIB")?);
    let capi = torch_lib.parent()?.parent()?.join("onnxruntime").join("capi");
    let mut found: Vec<PathBuf> = std::fs::read_dir(&capi)
        .ok()?
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name().and_then(|n| n.to_str()).is_some_and(|n| n.starts_with("libonnxruntime.so."))
        })
        .collect();
    found.sort();
    found.pop()
}

/// The process's ONNX Runtime environment (one per process), made on first use.
fn environment() -> Result<&'static ort::environment::Environment, EngineError> {
    static ENV: OnceLock<Result<ort::environment::Environment, EngineError>> = OnceLock::new();
    ENV.get_or_init(|| {
        let path = library_path().ok_or(EngineError::NotFound)?;
        if !path.is_file() {
            return Err(EngineError::NotFound);
        }
        ort::init_from(&path).map_err(runtime)?.with_name("handtree").build().map_err(runtime)
    })
    .as_ref()
    .map_err(Clone::clone)
}

/// Whether ONNX Runtime can be loaded here (the error says why not).
pub fn available() -> Result<(), EngineError> {
    environment().map(|_| ())
}

/// The network's inference graph as an ONNX model file's bytes (IR 8, opset 17): the outputs
/// the final pose reads ([`Heads::Pose`]), which is what `predict`, `test` and `live` run.
pub fn export(net: &TreeNet) -> Vec<u8> {
    export_as(net, Mode::Float, Heads::Pose)
}

/// The network's graph in `mode` (fp32, calibration, or int8 QDQ) with the outputs `heads`
/// asks for, serialized.
pub fn export_as(net: &TreeNet, mode: Mode, heads: Heads) -> Vec<u8> {
    let doc = match mode {
        Mode::Int8(_) => "global-to-local tree CNN (Madadi et al.), int8 QDQ; outputs in half-cube units",
        _ => "global-to-local tree CNN (Madadi et al.); outputs in half-cube units",
    };
    let mut g = GraphBuilder::new(mode);
    net.onnx_graph(&mut g, heads);
    g.finish("handtree", doc)
}

fn session(bytes: &[u8], threads: usize) -> Result<Session, EngineError> {
    Session::builder(environment()?)
        .map_err(runtime)?
        .with_optimization_level(GraphOptimizationLevel::Level3)
        .map_err(runtime)?
        .with_intra_threads(threads.max(1))
        .map_err(runtime)?
        .with_inter_threads(1)
        .map_err(runtime)?
        // Idle threads sleep instead of spinning: a spinning pool on a core another process
        // wants is what multiplies latency on a loaded machine.
        .with_intra_op_spinning(false)
        .map_err(runtime)?
        // A quantisation after a max-pool stays there: moved before it, the pool of the fp32
        // first block would run on uint8 in NCHW, ONNX Runtime's slow pool (GraphBuilder::conv_block).
        .with_disabled_optimizers("QDQPropagationTransformer")
        .map_err(runtime)?
        .commit_from_memory(bytes)
        .map_err(runtime)
}

/// The range of every quantisable activation of `net`'s graph of `heads` (each conv and gemm
/// output after its ReLU; the first block's after its pool) over the calibration crops `input`
/// (`[n, 1, S, S]` row-major), by layer name: static quantisation's calibration, by min/max.
pub fn calibrate(net: &TreeNet, input: &[f32], heads: Heads) -> Result<HashMap<String, Range>, EngineError> {
    calibrate_graph(&export_as(net, Mode::Calibrate, heads), net.config().input_size as i64, input)
}

/// The ranges of the `calib.<layer>` outputs of `graph` (written in [`Mode::Calibrate`], input
/// `input` of side `s`) over the crops `input` (`[n, 1, s, s]` row-major), by layer name.
pub fn calibrate_graph(graph: &[u8], s: i64, input: &[f32]) -> Result<HashMap<String, Range>, EngineError> {
    let mut session = session(graph, 1)?;
    let per = (s * s) as usize;
    assert!(!input.is_empty() && input.len().is_multiple_of(per), "calibration input of whole {s}x{s} crops");
    let mut ranges: HashMap<String, Range> = HashMap::new();
    // Batches of 16 bound the memory of the recorded activations.
    for chunk in input.chunks(16 * per) {
        let b = chunk.len() / per;
        let x = TensorRef::from_array_view(([b as i64, 1, s, s], chunk)).map_err(runtime)?;
        let results = session.run(ort::inputs!["input" => x]).map_err(runtime)?;
        for (name, value) in results.iter() {
            let Some(layer) = name.strip_prefix("calib.") else { continue };
            let (_, v) = value.try_extract_tensor::<f32>().map_err(runtime)?;
            let (lo, hi) =
                v.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
            let r = ranges.entry(layer.to_string()).or_insert(Range { min: lo, max: hi });
            (r.min, r.max) = (r.min.min(lo), r.max.max(hi));
        }
    }
    Ok(ranges)
}

/// The int8 inference graph of `net` ([`Heads::Pose`]), its activations calibrated on the
/// crops `calibration` (`[n, 1, S, S]` row-major).
pub fn quantise(net: &TreeNet, calibration: &[f32]) -> Result<Vec<u8>, EngineError> {
    Ok(export_as(net, Mode::Int8(calibrate(net, calibration, Heads::Pose)?), Heads::Pose))
}

/// An ONNX Runtime session of a graph with one output (the centre network's passes): input
/// `input` `[B, 1, S, S]`, output `[B, W]`.
pub struct OrtSingle {
    session: Mutex<Session>,
    output: String,
    input_size: i64,
}

impl std::fmt::Debug for OrtSingle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OrtSingle").field("output", &self.output).finish()
    }
}

impl OrtSingle {
    /// A session of `bytes` (an ONNX model with input `input` of side `size` and one output)
    /// with `threads` intra-op threads.
    pub fn from_bytes(bytes: &[u8], size: i64, threads: usize) -> Result<Self, EngineError> {
        let session = session(bytes, threads)?;
        let output = match session.outputs() {
            [one] => one.name().to_string(),
            other => return Err(runtime(format!("a one-output graph has {} outputs", other.len()))),
        };
        Ok(Self { session: Mutex::new(session), output, input_size: size })
    }

    /// The output for `input` (`[B, 1, S, S]` row-major), row-major, appended to `out`.
    pub fn run_into(&self, input: &[f32], batch: usize, out: &mut Vec<f32>) -> Result<(), EngineError> {
        let s = self.input_size;
        assert_eq!(input.len() as i64, batch as i64 * s * s, "input of {batch} crops of {s}x{s}");
        let x = TensorRef::from_array_view(([batch as i64, 1, s, s], input)).map_err(runtime)?;
        let mut session = self.session.lock().expect("an unpoisoned session");
        let results = session.run(ort::inputs!["input" => x]).map_err(runtime)?;
        let (_, values) = results[self.output.as_str()].try_extract_tensor::<f32>().map_err(runtime)?;
        out.extend_from_slice(values);
        Ok(())
    }
}

/// An ONNX Runtime session of a network, giving the same [`Outputs`] as
/// `TreeNet::forward_with(.., Fp32)` in evaluation mode, for the outputs its graph has (the
/// inference graph: those [`TreeNet::forward_pose`] computes).
pub struct OrtNet {
    session: Mutex<Session>,
    /// The graph's outputs, named as `TreeNet::onnx_graph` names them.
    outputs: Vec<String>,
    input_size: i64,
}

impl std::fmt::Debug for OrtNet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OrtNet").field("outputs", &self.outputs).finish()
    }
}

impl OrtNet {
    /// A session of `net` with `threads` intra-op threads (sequential execution: the graph's
    /// branches are small, and one pool keeps a busy second core from multiplying latency).
    pub fn new(net: &TreeNet, threads: usize) -> Result<Self, EngineError> {
        Self::from_bytes(&export(net), net.config().input_size as i64, threads)
    }

    /// A session of a graph `TreeNet::onnx_graph` wrote (fp32 or int8) whose input is
    /// `[B, 1, size, size]`; its outputs are read from the graph.
    pub fn from_bytes(bytes: &[u8], size: i64, threads: usize) -> Result<Self, EngineError> {
        let session = session(bytes, threads)?;
        let outputs = session.outputs().iter().map(|o| o.name().to_string()).collect();
        Ok(Self { session: Mutex::new(session), outputs, input_size: size })
    }

    /// The network's outputs for `input` (`[B, 1, S, S]` row-major, the network's input
    /// units), as CPU fp32 tensors in the slots of [`Outputs`].
    pub fn run(&self, input: &[f32], batch: usize) -> Result<Outputs, EngineError> {
        let s = self.input_size;
        assert_eq!(input.len() as i64, batch as i64 * s * s, "input of {batch} crops of {s}x{s}");
        let x = TensorRef::from_array_view(([batch as i64, 1, s, s], input)).map_err(runtime)?;
        let mut session = self.session.lock().expect("an unpoisoned session");
        let results = session.run(ort::inputs!["input" => x]).map_err(runtime)?;
        let mut out = Outputs {
            local: PARTS.iter().map(|_| None).collect(),
            quaternion: None,
            global: None,
            first_block: None,
        };
        for name in &self.outputs {
            let (shape, values) = results[name.as_str()].try_extract_tensor::<f32>().map_err(runtime)?;
            let t = Tensor::from_slice(values).view([shape[0], shape[1]]).to_kind(Kind::Float);
            match name.as_str() {
                "global" => out.global = Some(t),
                "quaternion" => out.quaternion = Some(t),
                other => {
                    let slot = other
                        .strip_prefix("local.")
                        .and_then(|part| PARTS.iter().position(|p| p.name() == part))
                        .ok_or_else(|| runtime(format!("the graph has an unknown output {other:?}")))?;
                    out.local[slot] = Some(t);
                }
            }
        }
        Ok(out)
    }
}
