//! The network's part of a run's configuration: the joints it predicts, its family, the tree
//! topology (nodes of conv blocks, leaves naming the part they serve), the widths and the
//! switches of the paper's ablation methods. Plain data; `tree_layout` resolves and checks it.

use handtree_core::{CropSpec, JointLayout};
use serde::{Deserialize, Serialize};

/// Which network family.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Architecture {
    /// The paper's tree: shared early blocks branching into finger and palm branches.
    Tree,
    /// Baseline: one chain of conv blocks with the tree's conv capacity, global pose only.
    SingleChannel,
    /// Baseline: one chain with the capacity of one tree path; branches only in FC layers.
    FcBranching,
}

/// A node of the tree: conv blocks applied to its parent's output. A node without children is a
/// leaf; a leaf names the part it serves (a finger or the palm).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TreeNode {
    /// Unique name (parameter names derive from it).
    pub name: String,
    /// The parent's name; empty for the root.
    #[serde(default)]
    pub parent: String,
    /// Output channels of each block (conv 3x3 + ReLU + 2x2 max-pool).
    pub channels: Vec<i64>,
    /// For leaves: `thumb`, `index`, `middle`, `ring`, `pinky` or `palm`.
    #[serde(default)]
    pub part: Option<String>,
}

/// The network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// The joints the network predicts (its branches' local poses, the palm viewpoint and the
    /// constraints follow from the layout): a dataset's own, or the canonical 21.
    #[serde(default)]
    pub joints: JointLayout,
    /// Network family.
    pub architecture: Architecture,
    /// Side S of the input crop (pixels).
    pub input_size: usize,
    /// Edge of the crop cube (mm).
    pub cube_mm: f64,
    /// The tree (for `single_channel` and `fc_branching`, the tree whose capacity they match).
    pub tree: Vec<TreeNode>,
    /// Channels of the feature vector each leaf's last conv (kernel = remaining map) produces.
    pub feature: i64,
    /// Width of the hidden FC layers of every head (the paper: 1024).
    pub hidden: i64,
    /// Width of the fusion network's hidden layer (the paper: 1024).
    pub fusion_hidden: i64,
    /// Dropout probability between hidden FC layers.
    pub dropout: f64,
    /// Local poses include the palm joints (methods 2+); false: a finger's own joints (1:local).
    pub local_palm: bool,
    /// The palm branch regresses the viewpoint quaternion (4+); false: it regresses palm joints.
    pub viewpoint: bool,
    /// The fusion network and its global pose (4+).
    pub fusion: bool,
    /// The final pose takes its palm joints from the quaternion (7:6+palm).
    pub palm_from_viewpoint: bool,
}

impl ModelConfig {
    /// The crop the network reads.
    pub fn crop_spec(&self) -> CropSpec {
        CropSpec { cube_mm: self.cube_mm, size: self.input_size }
    }
}
