//! The resolved structure of a network, before any tensor exists: which parts a leaf serves
//! (the five fingers and the palm, paper Fig. 2), the tree's nodes in topological order with
//! their channels and map sizes, the baselines' chains, and the conv cost. Configuration
//! checks the tree with it; the network builds its layers from it.

use handtree_core::{Finger, HandLayout};

use crate::model_config::{Architecture, ModelConfig, TreeNode};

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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Preset, RunConfig, Variant};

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
