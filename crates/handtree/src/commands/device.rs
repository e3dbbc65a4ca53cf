//! `--device cpu|cuda`, shared by the verbs that run the network.

use anyhow::{Result, bail};
use clap::Args;
use handtree_model::Device;

/// The device to run the network on.
#[derive(Args, Debug, Clone)]
pub struct DeviceArg {
    /// `cpu`, or `cuda` (`cuda:N`) where libtorch finds a GPU.
    #[arg(long = "device", default_value = "cpu")]
    pub name: String,
}

impl DeviceArg {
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
