//! `--device cpu|cuda`, shared by the verbs that run the network.

use anyhow::{Context, Result, bail};
use clap::Args;
use clap::builder::{PossibleValuesParser, TypedValueParser};
use handtree_model::Device;
use handtree_model::model::Engine;

/// The device to run the network on.
#[derive(Args, Debug, Clone)]
pub struct DeviceArg {
    /// `cpu`, or `cuda` (`cuda:N`) where libtorch finds a GPU.
    #[arg(long = "device", default_value = "cpu")]
    pub name: String,
    /// Where a trained network runs inference (predict, test, eval --model, reports):
    /// `auto` (ONNX Runtime on the CPU where it is installed, else libtorch), `onnxruntime`,
    /// `onnxruntime-int8` (quantised, calibrated on the run's training crops; kept in the run
    /// folder as model_int8.onnx; the centre network too where the run's config says
    /// centre.int8 = true), `libtorch`. Training always runs on libtorch.
    #[arg(long, default_value = "auto", value_parser = engine_arg())]
    pub engine: Engine,
}

/// `--engine`: the names of [`Engine::ALL`].
pub fn engine_arg() -> impl TypedValueParser<Value = Engine> {
    PossibleValuesParser::new(Engine::ALL.map(Engine::name)).map(|s| s.parse().expect("a listed name"))
}

impl DeviceArg {
    /// Loads the run in `dir` for inference on this device and engine.
    pub fn load(&self, dir: &std::path::Path) -> Result<handtree_model::model::Model> {
        let run = handtree_model::run_dir::RunDir::new(dir);
        let mut model = handtree_model::model::Model::load(&run, self.device()?)
            .with_context(|| format!("{}: cannot load the run", dir.display()))?;
        model.use_engine(self.engine, &run)?;
        Ok(model)
    }

    /// The libtorch device.
    pub fn device(&self) -> Result<Device> {
        match self.name.as_str() {
            "cpu" => Ok(Device::Cpu),
            s if s == "cuda" || s.starts_with("cuda:") => {
                if let Err(why) = handtree_model::load_cuda_backend() {
                    bail!("--device {s}: libtorch's CUDA backend could not be loaded: {why}");
                }
                if !handtree_model::cuda_available() {
                    bail!("--device {s}: no CUDA device is available to libtorch here");
                }
                let n = s.strip_prefix("cuda:").map(str::parse).transpose()?.unwrap_or(0);
                Ok(Device::Cuda(n))
            }
            s => bail!("unknown device {s:?} (cpu, cuda, cuda:N)"),
        }
    }
}
