//! The network's part of a run's configuration: the joints it predicts, its family, the tree
//! topology (nodes of conv blocks, leaves naming the part they serve), the widths and the
//! switches of the paper's ablation methods. Plain data; `tree_layout` resolves and checks it.

use handtree_core::{CropSpec, JointLayout};
use serde::{Deserialize, Serialize};

/// Most further crops a frame (`ModelConfig::recentre`): the third gains under 0.2 mm on the
/// synthetic sets (docs/real.md), so more only costs.
pub const MAX_RECENTRE: usize = 8;

/// Most test-time turns of each re-centred crop (`ModelConfig::turns_deg`): each is one more
/// pose pass per crop.
pub const MAX_TURNS: usize = 8;

/// The largest test-time turn (degrees, either way): past a quarter turn the upright crop's
/// fingers point sideways, a view the network's training crops do not hold.
pub const MAX_TURN_DEG: f64 = 90.0;

/// Checks test-time turns (degrees; `ModelConfig::turns_deg`, `--turns`): at most
/// [`MAX_TURNS`], each finite, not 0 (the crop itself is always read) and within
/// ±[`MAX_TURN_DEG`]. The one check for the configuration and the command line.
pub fn check_turns(turns_deg: &[f64]) -> Result<(), String> {
    if turns_deg.len() > MAX_TURNS {
        return Err(format!("{} turns given: at most {MAX_TURNS}", turns_deg.len()));
    }
    match turns_deg.iter().find(|d| !d.is_finite() || **d == 0.0 || d.abs() > MAX_TURN_DEG) {
        Some(d) => Err(format!(
            "turn {d} degrees out of range: each turn is non-zero and within ±{MAX_TURN_DEG} degrees"
        )),
        None => Ok(()),
    }
}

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

/// Which palm joints the viewpoint's rigid template covers: the joints whose rotation from the
/// template is the palm branch's quaternion target (paper section 3.1), and those method 7 places
/// by rotating the template.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ViewpointPalm {
    /// Every palm joint of the layout (canonical: wrist, thumb CMC, index and pinky MCP); runs
    /// from before the setting.
    #[default]
    All,
    /// The palm joints without the thumb's (the canonical thumb CMC, the palm's most mobile
    /// joint, which a rigid template places wherever the palm's rotation puts it): the
    /// quaternion is fitted to the rest, and method 7 takes the thumb's palm joint from the
    /// fused pose. Needs three palm joints besides the thumb's.
    WithoutThumb,
}

/// The palm branch's heads where it regresses the viewpoint (methods 4+).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PalmHead {
    /// One hidden layer on the palm's feature vector, whose output both gives the quaternion
    /// and feeds the fusion network: what runs from before the setting have (hence the serde
    /// default); 0.30 mm worse than `Paper` cross-subject (docs/training.md, decision 5).
    #[default]
    Compact,
    /// As the paper's text gives every branch (section 3.1): a local head of two hidden
    /// layers with dropout between them giving the quaternion, and a global head of two more
    /// feeding the fusion network. The presets' choice.
    Paper,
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

/// The network's settings: its joints, family, tree, widths, the ablation methods' switches, and
/// the test-time choices its crops are read with (`roll`, `recentre`, `turns_deg`).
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
    /// The palm branch's heads where it regresses the viewpoint.
    #[serde(default)]
    pub palm_head: PalmHead,
    /// The palm joints the viewpoint covers (see [`ModelConfig::viewpoint_joints`]).
    #[serde(default)]
    pub viewpoint_palm: ViewpointPalm,
    /// How crops are turned in their plane before the network reads them, in training and at
    /// inference alike (`handtree_core::upright`): `as_seen` (the default, and runs from
    /// before the setting), `arm_down` (the arm as the mean of every crossing of the ring) or
    /// `arm_down_widest` (the arm as the widest crossing).
    #[serde(default)]
    pub roll: handtree_core::CropRoll,
    /// More crops of each frame on the depth path (`predict`, `test`, `live`, `eval --model` and
    /// the run's report, the real-frame check; not with a centres file or the labels' centres),
    /// each centred at the palm centre (camera mm) of the joints the frame's last crop gave: the
    /// centre the training crops have, where the depth path's lies a few cm off it on hard
    /// frames. The pose is the mean of every crop's joints (`inference::recentre`). 0 (the
    /// presets', and runs from before the setting): one crop. Each costs one more pose pass a
    /// frame: with 2, `live` ran 0.71-0.77x the one-crop frame rate on 2 AVX2 cores. The training log's curve is
    /// the one crop. The shipped model sets 2 (docs/real.md, "Crops centred again").
    #[serde(default)]
    pub recentre: usize,
    /// Test-time turns (degrees in the crop's plane, from +u towards +v, after the upright turn
    /// of `roll`): each re-centred crop ([`Self::recentre`]) is read again turned by each, its
    /// joints brought back to the camera through its own crop's transform, and the pose is the
    /// mean of every crop's joints (`inference::recentre`; the next crop is centred at the palm
    /// of the mean of one pass's views). Test-time augmentation over the in-plane rotation: the
    /// arm's direction, which turns crops upright, is a few degrees off on any frame. Empty (the
    /// presets', and runs from before the setting): none; none either without re-centred crops.
    /// Each costs one more pose pass per re-centred crop.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub turns_deg: Vec<f64>,
}

impl ModelConfig {
    /// The joints of the layout the viewpoint covers, in the palm's order: the palm template's
    /// joints, the quaternion's target and method 7's rigidly placed joints.
    pub fn viewpoint_joints(&self) -> Vec<usize> {
        let hand = self.joints.hand();
        match self.viewpoint_palm {
            ViewpointPalm::All => hand.palm.to_vec(),
            ViewpointPalm::WithoutThumb => hand
                .palm
                .iter()
                .copied()
                .filter(|&j| hand.finger_of(j) != Some(handtree_core::Finger::Thumb))
                .collect(),
        }
    }

    /// The crop the network reads.
    pub fn crop_spec(&self) -> CropSpec {
        CropSpec { cube_mm: self.cube_mm, size: self.input_size }
    }
}
