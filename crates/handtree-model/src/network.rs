//! The global-to-local network (paper section 3.1, Fig. 2) built from a [`ModelConfig`]:
//! a tree of conv blocks (conv 3x3 + ReLU + 2x2 max-pool) whose leaves end in a conv covering
//! the remaining map (a feature vector); per finger leaf a local head (FC, dropout, FC -> local
//! pose) and a global head (FC, dropout, FC); the palm leaf's quaternion head; and the fusion
//! network (concat, dropout, FC -> the 3n global pose). Also the two baselines of the ablation.
//!
//! Parameter names follow the PyTorch convention (`tree.root.0.weight`, `heads.index.local1.bias`,
//! ...) so that the safetensors checkpoints load into an equivalent `nn.Module`.

use handtree_core::{Finger, HandLayout};
use tch::nn;
use tch::{Kind, Tensor};

use crate::config::{Architecture, ModelConfig, TreeNode};

/// The parts a leaf serves, in output order: the five fingers, then the palm.
pub const PARTS: [Part; 6] = [
    Part::Finger(Finger::Thumb),
    Part::Finger(Finger::Index),
    Part::Finger(Finger::Middle),
    Part::Finger(Finger::Ring),
    Part::Finger(Finger::Pinky),
    Part::Palm,
];

/// What a leaf's local pose covers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    /// A finger.
    Finger(Finger),
    /// The palm.
    Palm,
}

impl Part {
    /// Name in configs and parameter names.
    pub fn name(self) -> &'static str {
        match self {
            Part::Finger(f) => f.name(),
            Part::Palm => "palm",
        }
    }

    fn parse(s: &str) -> Option<Part> {
        PARTS.into_iter().find(|p| p.name() == s)
    }

    /// The joints (of `layout`) of this part's local pose: a finger's own, plus the palm
    /// joints when `local_palm` (methods 2+); the palm's.
    pub fn local_joints(self, layout: &HandLayout, local_palm: bool) -> Vec<usize> {
        match self {
            Part::Finger(f) => layout.local_pose(f, local_palm),
            Part::Palm => layout.palm.to_vec(),
        }
    }
}

/// The resolved structure of a network: conv chains (node, parent, channels) in topological
/// order and, per part, the leaf feeding it. Pure configuration, no tensors.
#[derive(Debug, Clone, PartialEq)]
pub struct TreeLayout {
    /// Nodes in topological order (a parent before its children).
    pub nodes: Vec<TreeNode>,
    /// For each node, the index of its parent in `nodes` (None for the root).
    pub parents: Vec<Option<usize>>,
    /// Input channels of each node.
    pub in_channels: Vec<i64>,
    /// Side of the map each node outputs.
    pub out_size: Vec<usize>,
    /// The leaves (node indices) whose feature vectors exist.
    pub leaves: Vec<usize>,
    /// Per part (in [`PARTS`] order), the leaf (index into `leaves`) that serves it.
    pub part_leaf: [usize; 6],
}

fn conv_params(c_in: i64, c_out: i64, k: i64) -> i64 {
    c_in * c_out * k * k + c_out
}

impl TreeLayout {
    /// Resolves and checks the model's structure.
    pub fn new(m: &ModelConfig) -> Result<Self, String> {
        let tree = Self::from_nodes(&m.tree, m.input_size)?;
        match m.architecture {
            Architecture::Tree => Ok(tree),
            Architecture::FcBranching => {
                // One tree path's blocks (the one down to the index finger), shared by all parts.
                let mut path = Vec::new();
                let mut n = Some(tree.leaf_of(Part::Finger(Finger::Index)));
                while let Some(i) = n {
                    path.push(tree.nodes[i].channels.clone());
                    n = tree.parents[i];
                }
                let channels: Vec<i64> = path.into_iter().rev().flatten().collect();
                Self::chain(&channels, m.input_size)
            }
            Architecture::SingleChannel => {
                // The index path widened until its conv parameters match the whole tree's.
                let target = tree.conv_parameters(m.feature);
                let mut path = Vec::new();
                let mut n = Some(tree.leaf_of(Part::Finger(Finger::Index)));
                while let Some(i) = n {
                    path.push(tree.nodes[i].channels.clone());
                    n = tree.parents[i];
                }
                let base: Vec<i64> = path.into_iter().rev().flatten().collect();
                let widen =
                    |f: f64| base.iter().map(|&c| ((c as f64 * f).round() as i64).max(1)).collect::<Vec<_>>();
                let (mut lo, mut hi) = (1.0f64, 16.0f64);
                for _ in 0..60 {
                    let mid = 0.5 * (lo + hi);
                    let p = Self::chain(&widen(mid), m.input_size)?.conv_parameters(m.feature);
                    if p < target { lo = mid } else { hi = mid }
                }
                Self::chain(&widen(hi), m.input_size)
            }
        }
    }

    /// A single chain of blocks whose one leaf serves every part.
    fn chain(channels: &[i64], input_size: usize) -> Result<Self, String> {
        let nodes = vec![TreeNode {
            name: "trunk".into(),
            parent: String::new(),
            channels: channels.to_vec(),
            part: Some("all".into()),
        }];
        let out = input_size >> channels.len();
        if out == 0 {
            return Err(format!("{} blocks pool a {input_size}-pixel input away", channels.len()));
        }
        Ok(Self {
            nodes,
            parents: vec![None],
            in_channels: vec![1],
            out_size: vec![out],
            leaves: vec![0],
            part_leaf: [0; 6],
        })
    }

    fn from_nodes(given: &[TreeNode], input_size: usize) -> Result<Self, String> {
        let find = |name: &str| given.iter().position(|n| n.name == name);
        for (i, n) in given.iter().enumerate() {
            if given[..i].iter().any(|m| m.name == n.name) {
                return Err(format!("tree node {:?} appears twice", n.name));
            }
            if n.channels.is_empty() || n.channels.iter().any(|&c| c <= 0) {
                return Err(format!("tree node {:?} needs positive block channels", n.name));
            }
            if !n.parent.is_empty() && find(&n.parent).is_none() {
                return Err(format!("tree node {:?}: parent {:?} does not exist", n.name, n.parent));
            }
        }
        let roots: Vec<usize> = (0..given.len()).filter(|&i| given[i].parent.is_empty()).collect();
        if roots.len() != 1 {
            return Err(format!("the tree needs exactly one root, found {}", roots.len()));
        }
        // Topological order by breadth-first walk from the root (cycles never get reached).
        let mut order = vec![roots[0]];
        let mut k = 0;
        while k < order.len() {
            let name = &given[order[k]].name;
            order.extend((0..given.len()).filter(|&i| &given[i].parent == name));
            k += 1;
        }
        if order.len() != given.len() {
            return Err("the tree has nodes unreachable from the root (a cycle?)".into());
        }
        let nodes: Vec<TreeNode> = order.iter().map(|&i| given[i].clone()).collect();
        let index = |name: &str| nodes.iter().position(|n| n.name == name);
        let parents: Vec<Option<usize>> =
            nodes.iter().map(|n| if n.parent.is_empty() { None } else { index(&n.parent) }).collect();
        let mut in_channels = vec![1i64; nodes.len()];
        let mut out_size = vec![0usize; nodes.len()];
        for i in 0..nodes.len() {
            let (cin, size_in) = match parents[i] {
                None => (1, input_size),
                Some(p) => (*nodes[p].channels.last().unwrap(), out_size[p]),
            };
            in_channels[i] = cin;
            out_size[i] = size_in >> nodes[i].channels.len();
            if out_size[i] == 0 {
                return Err(format!(
                    "tree node {:?}: the map is pooled away (input {input_size})",
                    nodes[i].name
                ));
            }
        }
        let leaves: Vec<usize> = (0..nodes.len()).filter(|&i| !parents.contains(&Some(i))).collect();
        let mut part_leaf = [usize::MAX; 6];
        for (li, &n) in leaves.iter().enumerate() {
            let part = nodes[n].part.as_deref().and_then(Part::parse).ok_or_else(|| {
                format!(
                    "leaf {:?} must name its part (thumb, index, middle, ring, pinky or palm)",
                    nodes[n].name
                )
            })?;
            let slot = PARTS.iter().position(|p| *p == part).expect("a part");
            if part_leaf[slot] != usize::MAX {
                return Err(format!("two leaves serve {}", part.name()));
            }
            part_leaf[slot] = li;
        }
        if let Some(slot) = part_leaf.iter().position(|&l| l == usize::MAX) {
            return Err(format!("no leaf serves {}", PARTS[slot].name()));
        }
        Ok(Self { nodes, parents, in_channels, out_size, leaves, part_leaf })
    }

    /// The node index of the leaf serving `part`.
    pub fn leaf_of(&self, part: Part) -> usize {
        self.leaves[self.part_leaf[PARTS.iter().position(|p| *p == part).expect("a part")]]
    }

    /// Multiply-adds of all conv layers for one image of side `input_size` (each 3x3 conv runs
    /// at its block's input resolution; the leaf convs produce one feature vector each).
    pub fn conv_flops(&self, input_size: usize, feature: i64) -> f64 {
        let mut total = 0.0;
        let mut size_out = vec![0usize; self.nodes.len()];
        for (i, n) in self.nodes.iter().enumerate() {
            let mut size = self.parents[i].map_or(input_size, |p| size_out[p]);
            let mut c = self.in_channels[i];
            for &o in &n.channels {
                total += (size * size) as f64 * (c * o * 9) as f64;
                c = o;
                size /= 2;
            }
            size_out[i] = size;
        }
        for &l in &self.leaves {
            let k = self.out_size[l] as i64;
            total += (*self.nodes[l].channels.last().unwrap() * feature * k * k) as f64;
        }
        total
    }

    /// Parameters of all conv layers, leaf convs (to `feature` channels) included.
    pub fn conv_parameters(&self, feature: i64) -> i64 {
        let mut total = 0;
        for (i, n) in self.nodes.iter().enumerate() {
            let mut c = self.in_channels[i];
            for &o in &n.channels {
                total += conv_params(c, o, 3);
                c = o;
            }
        }
        for &l in &self.leaves {
            total += conv_params(*self.nodes[l].channels.last().unwrap(), feature, self.out_size[l] as i64);
        }
        total
    }
}

/// Two hidden FC layers with dropout between them (the paper's head).
#[derive(Debug)]
struct Hidden {
    fc1: nn::Linear,
    fc2: nn::Linear,
}

/// Output layers start at zero (the crop centre; the identity quaternion), so that the first
/// steps' squared errors in mm are those of the mean pose, not of a random one.
fn output_layer(p: nn::Path<'_>, input: i64, output: i64) -> nn::Linear {
    let zero =
        nn::LinearConfig { ws_init: nn::Init::Const(0.0), bs_init: Some(nn::Init::Const(0.0)), bias: true };
    nn::linear(p, input, output, zero)
}

impl Hidden {
    fn new(p: nn::Path<'_>, input: i64, hidden: i64) -> Self {
        Self {
            fc1: nn::linear(&p / "fc1", input, hidden, Default::default()),
            fc2: nn::linear(&p / "fc2", hidden, hidden, Default::default()),
        }
    }
    fn forward(&self, x: &Tensor, dropout: f64, train: bool) -> Tensor {
        x.apply(&self.fc1).relu().dropout(dropout, train).apply(&self.fc2).relu()
    }
}

/// The heads of one part.
#[derive(Debug)]
struct PartHeads {
    local: Option<(Hidden, nn::Linear)>,
    global: Option<Hidden>,
    quaternion: Option<(nn::Linear, nn::Linear)>,
}

/// What one forward pass produces. Poses are joint offsets from the crop centre, normalised by
/// half the cube (x, y, z in [-1, 1] inside the cube), in the camera's axes.
#[derive(Debug)]
pub struct Outputs {
    /// Per part (in [`PARTS`] order), its local pose `[B, 3 m]` where it has a local head.
    pub local: Vec<Option<Tensor>>,
    /// The viewpoint quaternion `[B, 4]` (w, x, y, z), unit length, where the model has one.
    pub quaternion: Option<Tensor>,
    /// The global pose `[B, 3 J]` (J the layout's joints), where the model has the fusion network.
    pub global: Option<Tensor>,
}

/// The network, its parameters in a [`nn::VarStore`].
#[derive(Debug)]
pub struct TreeNet {
    config: ModelConfig,
    layout: TreeLayout,
    blocks: Vec<Vec<nn::Conv2D>>,
    leaf_convs: Vec<nn::Conv2D>,
    heads: Vec<PartHeads>,
    fusion: Option<(nn::Linear, nn::Linear)>,
}

impl TreeNet {
    /// Builds the network's parameters under `root`.
    pub fn new(root: &nn::Path<'_>, config: &ModelConfig) -> Result<Self, String> {
        let layout = TreeLayout::new(config)?;
        let conv3 = nn::ConvConfig { padding: 1, ..Default::default() };
        let tree = root / "tree";
        let mut blocks = Vec::new();
        for (i, n) in layout.nodes.iter().enumerate() {
            let p = &tree / n.name.as_str();
            let mut c = layout.in_channels[i];
            let mut convs = Vec::new();
            for (k, &o) in n.channels.iter().enumerate() {
                convs.push(nn::conv2d(&p / k, c, o, 3, conv3));
                c = o;
            }
            blocks.push(convs);
        }
        let leaf_convs = layout
            .leaves
            .iter()
            .map(|&l| {
                let n = &layout.nodes[l];
                let k = layout.out_size[l] as i64;
                nn::conv2d(
                    &tree / n.name.as_str() / "feature",
                    *n.channels.last().unwrap(),
                    config.feature,
                    k,
                    Default::default(),
                )
            })
            .collect();
        let heads_root = root / "heads";
        let (f, h) = (config.feature, config.hidden);
        let local_heads = config.architecture != Architecture::SingleChannel;
        let mut heads = Vec::new();
        for part in PARTS {
            let p = &heads_root / part.name();
            let is_palm = part == Part::Palm;
            let quaternion = (is_palm && config.viewpoint).then(|| {
                let q2 = output_layer(&p / "quat2", h, 4);
                tch::no_grad(|| {
                    q2.bs
                        .as_ref()
                        .expect("a bias")
                        .shallow_clone()
                        .copy_(&Tensor::from_slice(&[1.0f32, 0.0, 0.0, 0.0]))
                });
                (nn::linear(&p / "quat1", f, h, Default::default()), q2)
            });
            let local = (local_heads && !(is_palm && config.viewpoint)).then(|| {
                let out = 3 * part.local_joints(config.joints.hand(), config.local_palm).len() as i64;
                (Hidden::new(&p / "local", f, h), output_layer(&p / "local_out", h, out))
            });
            let global = (config.fusion && quaternion.is_none()).then(|| Hidden::new(&p / "global", f, h));
            heads.push(PartHeads { local, global, quaternion });
        }
        // Baselines with one leaf feed the fusion once, not once per part.
        if layout.leaves.len() == 1 {
            for h in heads.iter_mut().skip(1) {
                h.global = None;
            }
        }
        let fusion = config.fusion.then(|| {
            let inputs: i64 = heads
                .iter()
                .map(|ph| if ph.global.is_some() || ph.quaternion.is_some() { h } else { 0 })
                .sum();
            let p = root / "fusion";
            (
                nn::linear(&p / "fc", inputs, config.fusion_hidden, Default::default()),
                output_layer(&p / "out", config.fusion_hidden, 3 * config.joints.len() as i64),
            )
        });
        Ok(Self { config: config.clone(), layout, blocks, leaf_convs, heads, fusion })
    }

    /// The model configuration.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// The resolved structure.
    pub fn layout(&self) -> &TreeLayout {
        &self.layout
    }

    /// The resolved structure as JSON (conv chains, leaf convs, heads, fusion), from which the
    /// PyTorch reference script (`scripts/reference_pytorch.py`) builds the same network.
    pub fn describe(&self) -> serde_json::Value {
        let l = &self.layout;
        let nodes: Vec<_> = l
            .nodes
            .iter()
            .enumerate()
            .map(|(i, n)| serde_json::json!({"name": n.name, "parent": l.parents[i], "in": l.in_channels[i], "channels": n.channels}))
            .collect();
        let leaves: Vec<_> = l
            .leaves
            .iter()
            .map(|&n| serde_json::json!({"node": n, "in": l.nodes[n].channels.last(), "kernel": l.out_size[n], "feature": self.config.feature}))
            .collect();
        let heads: Vec<_> = PARTS
            .iter()
            .zip(&self.heads)
            .enumerate()
            .map(|(slot, (part, h))| {
                let local =
                    h.local.as_ref().map(|_| 3 * part.local_joints(self.config.joints.hand(), self.config.local_palm).len());
                serde_json::json!({"part": part.name(), "leaf": l.part_leaf[slot], "local": local, "global": h.global.is_some(), "quaternion": h.quaternion.is_some()})
            })
            .collect();
        let fused: i64 = self
            .heads
            .iter()
            .map(|h| if h.global.is_some() || h.quaternion.is_some() { self.config.hidden } else { 0 })
            .sum();
        serde_json::json!({
            "input_size": self.config.input_size,
            "dropout": self.config.dropout,
            "hidden": self.config.hidden,
            "nodes": nodes,
            "leaves": leaves,
            "heads": heads,
            "fusion": self.fusion.as_ref().map(|_| serde_json::json!({"in": fused, "hidden": self.config.fusion_hidden, "out": 3 * self.config.joints.len()})),
        })
    }

    /// One forward pass.
    ///
    /// # Shapes
    /// `input`: `[B, 1, S, S]`, depth relative to the centre divided by half the cube.
    pub fn forward(&self, input: &Tensor, train: bool) -> Outputs {
        let dropout = self.config.dropout;
        let mut maps: Vec<Option<Tensor>> = (0..self.layout.nodes.len()).map(|_| None).collect();
        for (i, convs) in self.blocks.iter().enumerate() {
            let mut x = match self.layout.parents[i] {
                None => input.shallow_clone(),
                Some(p) => maps[p].as_ref().expect("parents first").shallow_clone(),
            };
            for c in convs {
                x = x.apply(c).relu().max_pool2d_default(2); // [B, C, s/2, s/2]
            }
            maps[i] = Some(x);
        }
        // [B, F] per leaf.
        let features: Vec<Tensor> = self
            .layout
            .leaves
            .iter()
            .zip(&self.leaf_convs)
            .map(|(&l, c)| maps[l].as_ref().expect("computed").apply(c).relu().flatten(1, -1))
            .collect();
        let mut local = Vec::with_capacity(6);
        let mut fused = Vec::new();
        let mut quaternion = None;
        for (slot, heads) in self.heads.iter().enumerate() {
            let feat = &features[self.layout.part_leaf[slot]];
            local.push(
                heads.local.as_ref().map(|(hidden, out)| hidden.forward(feat, dropout, train).apply(out)),
            );
            if let Some(g) = &heads.global {
                fused.push(g.forward(feat, dropout, train));
            }
            if let Some((q1, q2)) = &heads.quaternion {
                let qf = feat.apply(q1).relu(); // [B, H]: the viewpoint features fused below
                let q = qf.apply(q2);
                let norm = (q.square().sum_dim_intlist([1i64].as_slice(), true, None) + 1e-12).sqrt();
                quaternion = Some(&q / norm);
                fused.push(qf);
            }
        }
        let global = self.fusion.as_ref().map(|(fc, out)| {
            Tensor::cat(&fused, 1).dropout(dropout, train).apply(fc).relu().apply(out) // [B, 3n]
        });
        Outputs { local, quaternion, global }
    }
}

/// Number of scalar parameters of a var store.
pub fn parameter_count(vs: &nn::VarStore) -> i64 {
    vs.trainable_variables().iter().map(|t| t.numel() as i64).sum()
}

/// Ensures a module-like use of `Tensor` kinds stays f32.
pub const KIND: Kind = Kind::Float;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Preset, RunConfig, Variant};
    use tch::Device;

    #[test]
    fn every_variant_builds_and_outputs_the_right_shapes() {
        for v in Variant::ALL {
            let c = RunConfig::preset(Preset::Cpu).with_variant(v).unwrap();
            let vs = nn::VarStore::new(Device::Cpu);
            let net = TreeNet::new(&vs.root(), &c.model).unwrap();
            let s = c.model.input_size as i64;
            let out = net.forward(&Tensor::zeros([2, 1, s, s], (KIND, Device::Cpu)), true);
            assert_eq!(out.global.is_some(), c.model.fusion, "{v}");
            assert_eq!(out.quaternion.is_some(), c.model.viewpoint, "{v}");
            if let Some(g) = &out.global {
                assert_eq!(g.size(), [2, 63]);
            }
            for (slot, l) in out.local.iter().enumerate() {
                if let Some(l) = l {
                    let want =
                        3 * PARTS[slot].local_joints(c.model.joints.hand(), c.model.local_palm).len() as i64;
                    assert_eq!(l.size(), [2, want], "{v} {}", PARTS[slot].name());
                }
            }
            if v == Variant::SingleChannel {
                assert!(out.local.iter().all(Option::is_none));
            }
        }
    }

    #[test]
    fn single_channel_matches_the_trees_conv_capacity() {
        let c = RunConfig::preset(Preset::Cpu);
        let tree = TreeLayout::new(&c.model).unwrap().conv_parameters(c.model.feature);
        let single = RunConfig::preset(Preset::Cpu).with_variant(Variant::SingleChannel).unwrap();
        let chain = TreeLayout::new(&single.model).unwrap().conv_parameters(single.model.feature);
        assert!((chain as f64 / tree as f64 - 1.0).abs() < 0.05, "{chain} vs {tree}");
    }

    #[test]
    fn bad_trees_are_explained() {
        let mut c = RunConfig::preset(Preset::Cpu);
        c.model.tree.retain(|n| n.name != "pinky");
        assert!(TreeLayout::new(&c.model).unwrap_err().contains("no leaf serves pinky"));
        let mut c = RunConfig::preset(Preset::Cpu);
        c.model.tree[3].parent = "nowhere".into();
        assert!(TreeLayout::new(&c.model).unwrap_err().contains("does not exist"));
        let mut c = RunConfig::preset(Preset::Cpu);
        c.model.input_size = 16;
        assert!(TreeLayout::new(&c.model).unwrap_err().contains("pooled away"));
    }
}
