//! `handtree export`: a trained pose network in the formats a user deploys or continues with
//! elsewhere. ONNX (the graph ONNX Runtime runs here, [`crate::onnx_engine::export`]), and
//! safetensors with the network's structure in the file's metadata, which
//! `scripts/handtree_model.py` turns back into a PyTorch `nn.Module` with the same outputs.
//!
//! Both give the network's raw outputs in half-cube units relative to the crop centre (x, y, z
//! per joint; multiply by cube/2 mm): `global` for models with the fusion network, `local.<part>`
//! otherwise, and `quaternion` where the palm is taken from the viewpoint. The ONNX graph is the
//! inference graph (`Heads::Pose`: a fused model's local heads, which only train, left out);
//! the safetensors file has every head, and `handtree_model.py` computes every output. The input is the crop as [`crate::batch::network_input`]
//! makes it: `[B, 1, S, S]`, depth relative to the centre divided by half the cube.

use std::collections::HashMap;
use std::path::Path;

use handtree_core::write_atomic;

use crate::error::{TrainError, run_err};
use crate::model::Model;
use crate::onnx_engine;

/// An export format. One list: [`ExportFormat::ALL`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExportFormat {
    /// ONNX, IR 8, opset 17, fp32.
    Onnx,
    /// safetensors (fp32, PyTorch parameter names) with `structure` and `config` metadata.
    Safetensors,
}

impl ExportFormat {
    /// Every format.
    pub const ALL: [ExportFormat; 2] = [ExportFormat::Onnx, ExportFormat::Safetensors];

    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            ExportFormat::Onnx => "onnx",
            ExportFormat::Safetensors => "safetensors",
        }
    }
}

impl std::str::FromStr for ExportFormat {
    type Err = handtree_core::UnknownName;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        handtree_core::parse_named(s, &ExportFormat::ALL, ExportFormat::name, "export format")
    }
}

/// Writes `model`'s pose network to `path` in `format`, atomically. Returns the bytes written.
pub fn export(model: &Model, format: ExportFormat, path: &Path) -> Result<usize, TrainError> {
    let bytes = match format {
        ExportFormat::Onnx => onnx_engine::export(&model.net),
        ExportFormat::Safetensors => safetensors_bytes(model)?,
    };
    write_atomic(path, &bytes).map_err(|e| run_err(path, e))?;
    Ok(bytes.len())
}

/// The weights as safetensors, with the structure (`TreeNet::describe`), the run's config
/// (TOML) and the crop's cube (mm) as metadata.
fn safetensors_bytes(model: &Model) -> Result<Vec<u8>, TrainError> {
    let named = model.named_params();
    let data: Vec<(String, Vec<u8>, Vec<usize>)> = named
        .iter()
        .map(|(name, t)| {
            let values = crate::network::tensor_values(t);
            let shape = t.size().iter().map(|&d| d as usize).collect();
            (name.clone(), values.iter().flat_map(|v| v.to_le_bytes()).collect(), shape)
        })
        .collect();
    let views = data
        .iter()
        .map(|(name, bytes, shape)| {
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), bytes)
                .map(|v| (name.as_str(), v))
                .map_err(|e| TrainError::Run(format!("{name}: {e}")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let metadata = HashMap::from([
        ("format".to_string(), "handtree".to_string()),
        ("structure".to_string(), model.net.describe().to_string()),
        ("config".to_string(), model.config.to_toml()),
        ("cube_mm".to_string(), model.config.model.cube_mm.to_string()),
    ]);
    safetensors::tensor::serialize(views, Some(metadata))
        .map_err(|e| TrainError::Run(format!("safetensors: {e}")))
}
