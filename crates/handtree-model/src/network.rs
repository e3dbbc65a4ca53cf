//! The global-to-local network (paper section 3.1, Fig. 2) built from a [`ModelConfig`]:
//! a tree of conv blocks (conv 3x3 + ReLU + 2x2 max-pool) whose leaves end in a conv covering
//! the remaining map (a feature vector); per finger leaf a local head (FC, dropout, FC -> local
//! pose) and a global head (FC, dropout, FC); the palm leaf's quaternion head; and the fusion
//! network (concat, dropout, FC -> the 3n global pose). Also the two baselines of the ablation.
//!
//! Parameter names follow the PyTorch convention (`tree.root.0.weight`, `heads.index.local1.bias`,
//! ...) so that the safetensors checkpoints load into an equivalent `nn.Module`.

use tch::nn;
use tch::{Kind, Tensor};

use crate::first_block::{FirstBlock, FirstBlockTape};
use crate::model_config::{Architecture, ModelConfig, PalmHead};
use crate::onnx::{Attribute, GraphBuilder};
use crate::precision::{ConvLayout, Precision};
pub use crate::tree_layout::{PARTS, Part, TreeLayout};

/// How one forward pass computes: with the fp32 parameters as they are, or in bf16 on casts of
/// them (see [`crate::precision`]). The casts are part of the autograd graph, so gradients reach
/// the fp32 parameters.
#[derive(Debug, Clone, Copy)]
struct Compute {
    bf16: bool,
}

impl Compute {
    fn cast(self, t: &Tensor) -> Tensor {
        if self.bf16 { t.to_kind(Kind::BFloat16) } else { t.shallow_clone() }
    }

    /// A stride-1 conv with `padding` px on each side, as built by [`TreeNet::new`] (tch keeps
    /// a conv's configuration private, so the padding is passed again here).
    fn conv(self, c: &nn::Conv2D, x: &Tensor, padding: i64) -> Tensor {
        if !self.bf16 {
            return x.apply(c);
        }
        let bias = c.bs.as_ref().map(|b| self.cast(b));
        x.conv2d(&self.cast(&c.ws), bias.as_ref(), [1, 1], [padding, padding], [1, 1], 1)
    }

    fn linear(self, l: &nn::Linear, x: &Tensor) -> Tensor {
        if !self.bf16 {
            return x.apply(l);
        }
        let bias = l.bs.as_ref().map(|b| self.cast(b));
        x.linear(&self.cast(&l.ws), bias.as_ref())
    }

    /// A network output handed to the loss: fp32 whatever the compute.
    fn output(self, t: Tensor) -> Tensor {
        if self.bf16 { t.to_kind(Kind::Float) } else { t }
    }
}

/// Padding of the blocks' 3x3 convs (px per side: "same" size before the 2x2 pool).
const BLOCK_PADDING: i64 = 1;

/// `t` (`[B, C, H, W]`) with channels_last strides: the same values, laid out channel-fastest,
/// with the strides PyTorch's `to(memory_format=torch.channels_last)` gives (`[HWC, 1, WC, C]`).
/// tch has no memory-format API, so the values are copied into an NHWC tensor and viewed back
/// as NCHW. Not `permute(..).contiguous()`: with one channel (the depth input, the first conv's
/// weights) that permutation is already contiguous, no copy is made and the strides stay NCHW,
/// which puts the first block, the largest maps, on libtorch's slow NCHW bf16 kernels and
/// adds a layout conversion before the second conv.
pub fn channels_last(t: &Tensor) -> Tensor {
    let [b, c, h, w] = t.size()[..] else { panic!("channels_last takes [B, C, H, W], got {:?}", t.size()) };
    let mut nhwc = Tensor::empty([b, h, w, c], (t.kind(), t.device()));
    nhwc.copy_(&t.permute([0, 2, 3, 1]));
    nhwc.permute([0, 3, 1, 2])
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
    fn forward(&self, x: &Tensor, dropout: f64, train: bool, k: Compute) -> Tensor {
        let h = k.linear(&self.fc1, x).relu().dropout(dropout, train);
        k.linear(&self.fc2, &h).relu()
    }
}

/// The palm's viewpoint head (see [`PalmHead`]): hidden layers, then the quaternion's output
/// layer.
#[derive(Debug)]
enum QuaternionHead {
    /// `quat1` (FC + ReLU; its output also feeds the fusion), `quat2`.
    Compact(nn::Linear, nn::Linear),
    /// `quat` (two FC layers, dropout between), `quat2`.
    Paper(Hidden, nn::Linear),
}

impl QuaternionHead {
    fn output(&self) -> &nn::Linear {
        match self {
            Self::Compact(_, out) | Self::Paper(_, out) => out,
        }
    }
}

/// The heads of one part.
#[derive(Debug)]
struct PartHeads {
    local: Option<(Hidden, nn::Linear)>,
    global: Option<Hidden>,
    quaternion: Option<QuaternionHead>,
}

impl PartHeads {
    /// Whether these heads feed the fusion network (a global head, or the compact viewpoint
    /// head's hidden layer).
    fn feeds_fusion(&self) -> bool {
        self.global.is_some() || matches!(self.quaternion, Some(QuaternionHead::Compact(..)))
    }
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
    /// Where the first block ran fused ([`crate::first_block`]), what its weight gradient is
    /// computed from after the backward pass: call [`Outputs::backward`], not the objective's
    /// own, so that the block's weights get theirs.
    pub first_block: Option<FirstBlockTape>,
}

impl Outputs {
    /// The backward pass of `objective` (a scalar computed from these outputs), the first
    /// block's weight gradient included where it ran fused: what every training step calls.
    pub fn backward(&self, objective: &Tensor) {
        objective.backward();
        if let Some(tape) = &self.first_block {
            tape.backward();
        }
    }
}

/// Which outputs a forward pass or an exported graph computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Heads {
    /// Every output: the local poses, the viewpoint and the global pose (training, the loss).
    All,
    /// What the final pose reads at inference ([`crate::loss::final_pose`]): the fused global
    /// pose (methods 4-6), or the local poses where there is no fusion; the viewpoint only where
    /// the palm is taken from it (7:6+palm). The local heads of a fused model are ~40 % of the
    /// paper preset's FC weights, computed for nothing at inference.
    Pose,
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
    precision: Precision,
    /// Conv weights and activations in channels_last on the CPU ([`TreeNet::set_precision`]).
    channels_last: bool,
    /// The first block computed by [`crate::first_block`] (fp32, channels_last, CPU).
    fused_first: Option<FirstBlock>,
}

impl TreeNet {
    /// Builds the network's parameters under `root`.
    pub fn new(root: &nn::Path<'_>, config: &ModelConfig) -> Result<Self, String> {
        let layout = TreeLayout::new(config)?;
        let conv3 = nn::ConvConfig { padding: BLOCK_PADDING, ..Default::default() };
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
                let hidden = match config.palm_head {
                    PalmHead::Compact => Err(nn::linear(&p / "quat1", f, h, Default::default())),
                    PalmHead::Paper => Ok(Hidden::new(&p / "quat", f, h)),
                };
                let q2 = output_layer(&p / "quat2", h, 4);
                tch::no_grad(|| {
                    q2.bs
                        .as_ref()
                        .expect("a bias")
                        .shallow_clone()
                        .copy_(&Tensor::from_slice(&[1.0f32, 0.0, 0.0, 0.0]))
                });
                match hidden {
                    Err(q1) => QuaternionHead::Compact(q1, q2),
                    Ok(hidden) => QuaternionHead::Paper(hidden, q2),
                }
            });
            let local = (local_heads && !(is_palm && config.viewpoint)).then(|| {
                let out = 3 * part.local_joints(config.joints.hand(), config.local_palm).len() as i64;
                (Hidden::new(&p / "local", f, h), output_layer(&p / "local_out", h, out))
            });
            let compact_viewpoint = matches!(quaternion, Some(QuaternionHead::Compact(..)));
            let global = (config.fusion && !compact_viewpoint).then(|| Hidden::new(&p / "global", f, h));
            heads.push(PartHeads { local, global, quaternion });
        }
        // Baselines with one leaf feed the fusion once, not once per part.
        if layout.leaves.len() == 1 {
            for h in heads.iter_mut().skip(1) {
                h.global = None;
            }
        }
        let fusion = config.fusion.then(|| {
            let inputs: i64 = heads.iter().map(|ph| if ph.feeds_fusion() { h } else { 0 }).sum();
            let p = root / "fusion";
            (
                nn::linear(&p / "fc", inputs, config.fusion_hidden, Default::default()),
                output_layer(&p / "out", config.fusion_hidden, 3 * config.joints.len() as i64),
            )
        });
        Ok(Self {
            config: config.clone(),
            layout,
            blocks,
            leaf_convs,
            heads,
            fusion,
            precision: Precision::Fp32,
            channels_last: false,
            fused_first: None,
        })
    }

    /// Sets the arithmetic of [`TreeNet::forward`] (a resolved precision: `Fp32` or `Bf16`; a
    /// new network computes in fp32 and NCHW) and its conv layout (a resolved
    /// [`ConvLayout`]). In channels_last on the CPU the conv weights take channels_last strides
    /// (their values unchanged; in bf16 their casts follow), and the input is laid out so, as
    /// oneDNN's fast kernels want them; call it before the optimiser's buffers are made, so that
    /// they match.
    pub fn set_precision(&mut self, precision: Precision, layout: ConvLayout, device: tch::Device) {
        assert!(precision != Precision::Auto, "resolve the precision first");
        self.precision = precision;
        self.channels_last = layout.resolve(device) == ConvLayout::ChannelsLast;
        self.set_fused_first_block(true);
        if self.channels_last {
            tch::no_grad(|| {
                for c in self.blocks.iter_mut().flatten().chain(self.leaf_convs.iter_mut()) {
                    let strided = channels_last(&c.ws);
                    c.ws.set_data(&strided);
                }
            });
        }
    }

    /// Whether the first block runs fused ([`crate::first_block`]): `on` takes effect where
    /// the network computes in fp32 and channels_last on the CPU and its first conv has a
    /// channel count the fused kernels cover; [`TreeNet::set_precision`] turns it on there.
    /// Off, the block is libtorch's conv, pool and ReLU (a reference for tests and timings).
    pub fn set_fused_first_block(&mut self, on: bool) {
        let fp32_channels_last = self.channels_last && self.precision == Precision::Fp32;
        self.fused_first = (on && fp32_channels_last)
            .then(|| FirstBlock::for_conv(&self.blocks[0][0], self.config.input_size))
            .flatten();
    }

    /// The arithmetic of [`TreeNet::forward`].
    pub fn precision(&self) -> Precision {
        self.precision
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
    /// PyTorch module (`scripts/handtree_model.py`, used by the reference scripts) builds the same network.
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
                let quaternion = h.quaternion.as_ref().map(|q| match q {
                    QuaternionHead::Compact(..) => "compact",
                    QuaternionHead::Paper(..) => "paper",
                });
                serde_json::json!({"part": part.name(), "leaf": l.part_leaf[slot], "local": local, "global": h.global.is_some(), "quaternion": quaternion})
            })
            .collect();
        let fused: i64 =
            self.heads.iter().map(|h| if h.feeds_fusion() { self.config.hidden } else { 0 }).sum();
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
    /// In bf16 the input is cast (and laid out channels_last on the CPU) and the outputs are
    /// cast back: [`Outputs`] are fp32 in every precision. Computes in the network's precision
    /// ([`TreeNet::set_precision`]).
    pub fn forward(&self, input: &Tensor, train: bool) -> Outputs {
        self.forward_with(input, train, self.precision)
    }

    /// Whether `heads` computes the local poses.
    fn computes_local(&self, heads: Heads) -> bool {
        heads == Heads::All || self.fusion.is_none()
    }

    /// Whether `heads` computes the viewpoint quaternion.
    fn computes_quaternion(&self, heads: Heads) -> bool {
        heads == Heads::All || self.config.palm_from_viewpoint
    }

    /// The outputs [`crate::loss::final_pose`] reads, in evaluation mode and fp32: what
    /// inference runs (the same values as [`TreeNet::forward_with`]'s for those outputs).
    pub fn forward_pose(&self, input: &Tensor) -> Outputs {
        self.forward_heads(input, false, Precision::Fp32, Heads::Pose)
    }

    /// [`TreeNet::forward`] in a given (resolved) precision: evaluation runs fp32, as a loaded
    /// run does, whatever the training computes in.
    pub fn forward_with(&self, input: &Tensor, train: bool, precision: Precision) -> Outputs {
        self.forward_heads(input, train, precision, Heads::All)
    }

    fn forward_heads(
        &self,
        input: &Tensor,
        train: bool,
        precision: Precision,
        heads_wanted: Heads,
    ) -> Outputs {
        let (want_local, want_quaternion) =
            (self.computes_local(heads_wanted), self.computes_quaternion(heads_wanted));
        let dropout = self.config.dropout;
        let k = Compute { bf16: precision.is_bf16() };
        let input = if self.channels_last { channels_last(&k.cast(input)) } else { k.cast(input) };
        let mut maps: Vec<Option<Tensor>> = (0..self.layout.nodes.len()).map(|_| None).collect();
        let mut first_block = None;
        for (i, convs) in self.blocks.iter().enumerate() {
            let mut x = match self.layout.parents[i] {
                None => input.shallow_clone(),
                Some(p) => maps[p].as_ref().expect("parents first").shallow_clone(),
            };
            let mut convs = convs.iter();
            if let (None, Some(fused)) = (self.layout.parents[i], self.fused_first) {
                let (y, tape) = fused.forward_conv(&x, convs.next().expect("a block"));
                (x, first_block) = (y, Some(tape));
            }
            for c in convs {
                // Pooled before the ReLU: the same values and gradients bit for bit (max and
                // ReLU commute), with a quarter of the elements to activate forwards and back
                // (4 % of the cpu preset's fp32 step, docs/training.md). The ONNX graphs keep
                // conv, ReLU, pool: ONNX Runtime fuses the ReLU into the conv.
                x = k.conv(c, &x, BLOCK_PADDING).max_pool2d_default(2).relu(); // [B, C, s/2, s/2]
            }
            maps[i] = Some(x);
        }
        // [B, F] per leaf.
        let features: Vec<Tensor> = self
            .layout
            .leaves
            .iter()
            .zip(&self.leaf_convs)
            .map(|(&l, c)| k.conv(c, maps[l].as_ref().expect("computed"), 0).relu().flatten(1, -1))
            .collect();
        let mut local = Vec::with_capacity(6);
        let mut fused = Vec::new();
        let mut quaternion = None;
        for (slot, heads) in self.heads.iter().enumerate() {
            let feat = &features[self.layout.part_leaf[slot]];
            local.push(
                heads
                    .local
                    .as_ref()
                    .filter(|_| want_local)
                    .map(|(hidden, out)| k.output(k.linear(out, &hidden.forward(feat, dropout, train, k)))),
            );
            if let Some(g) = &heads.global {
                fused.push(g.forward(feat, dropout, train, k));
            }
            if let Some(head) = &heads.quaternion {
                let compact = matches!(head, QuaternionHead::Compact(..));
                if !(want_quaternion || compact && self.fusion.is_some()) {
                    continue;
                }
                let qf = match head {
                    QuaternionHead::Compact(q1, _) => k.linear(q1, feat).relu(), // [B, H]
                    QuaternionHead::Paper(hidden, _) => hidden.forward(feat, dropout, train, k),
                };
                if want_quaternion {
                    let q = k.output(k.linear(head.output(), &qf));
                    let norm = (q.square().sum_dim_intlist([1i64].as_slice(), true, None) + 1e-12).sqrt();
                    quaternion = Some(&q / norm);
                }
                if compact {
                    fused.push(qf); // the compact head's features are the palm's fused ones
                }
            }
        }
        let global = self.fusion.as_ref().map(|(fc, out)| {
            let h = k.linear(fc, &Tensor::cat(&fused, 1).dropout(dropout, train)).relu();
            k.output(k.linear(out, &h)) // [B, 3n]
        });
        Outputs { local, quaternion, global, first_block }
    }
}

impl TreeNet {
    /// The network in evaluation mode (dropout is the identity there) as an ONNX graph, op for
    /// op as [`TreeNet::forward_with`] computes it in fp32: input `input` `[B, 1, S, S]`;
    /// outputs `local.<part>` (the parts with a local head), `quaternion` and `global` where
    /// the model has them and `heads_wanted` asks for them ([`Heads::Pose`]: what inference
    /// reads). Initializers carry the parameters' PyTorch names.
    pub fn onnx_graph(&self, g: &mut GraphBuilder, heads_wanted: Heads) {
        let (want_local, want_quaternion) =
            (self.computes_local(heads_wanted), self.computes_quaternion(heads_wanted));
        let s = self.config.input_size as i64;
        let input = g.input("input", [1, s, s]);
        let mut maps: Vec<String> = Vec::with_capacity(self.blocks.len());
        for (i, convs) in self.blocks.iter().enumerate() {
            let mut x = match self.layout.parents[i] {
                None => input.clone(),
                Some(p) => maps[p].clone(),
            };
            for (k, c) in convs.iter().enumerate() {
                let name = format!("tree.{}.{k}", self.layout.nodes[i].name);
                x = onnx_block(g, &x, c, &name, BLOCK_PADDING);
            }
            maps.push(x);
        }
        let features: Vec<String> = self
            .layout
            .leaves
            .iter()
            .zip(&self.leaf_convs)
            .map(|(&l, c)| {
                let name = format!("tree.{}.feature", self.layout.nodes[l].name);
                let (dims, w, b) = conv_values(c);
                g.map_conv(&maps[l], &name, &dims, &w, &b)
            })
            .collect();
        let mut fused = Vec::new();
        for (slot, heads) in self.heads.iter().enumerate() {
            let feat = &features[self.layout.part_leaf[slot]];
            let part = PARTS[slot].name();
            if let Some((hidden, out)) = heads.local.as_ref().filter(|_| want_local) {
                let h = onnx_hidden(g, feat, hidden, &format!("heads.{part}.local"));
                let y = onnx_linear(g, &h, out, &format!("heads.{part}.local_out"));
                g.output(&y, &format!("local.{part}"), out.ws.size()[0]);
            }
            if let Some(hidden) = &heads.global {
                fused.push(onnx_hidden(g, feat, hidden, &format!("heads.{part}.global")));
            }
            if let Some(head) = &heads.quaternion {
                let compact = matches!(head, QuaternionHead::Compact(..));
                if !(want_quaternion || compact && self.fusion.is_some()) {
                    continue;
                }
                let qf = match head {
                    QuaternionHead::Compact(q1, _) => {
                        let name = format!("heads.{part}.quat1");
                        let qf = onnx_linear(g, feat, q1, &name);
                        g.relu(&qf, &name)
                    }
                    QuaternionHead::Paper(hidden, _) => {
                        onnx_hidden(g, feat, hidden, &format!("heads.{part}.quat"))
                    }
                };
                if want_quaternion {
                    let q = onnx_linear(g, &qf, head.output(), &format!("heads.{part}.quat2"));
                    // q / sqrt(sum(q^2) + 1e-12), as forward() normalises it.
                    let sq = g.node("Mul", &[&q, &q], &[]);
                    let axes = g.int64s("quaternion.axes", &[1]);
                    let sum = g.node("ReduceSum", &[&sq, &axes], &[Attribute::Int("keepdims", 1)]);
                    let eps = g.weight("quaternion.eps", &[1], &[1e-12]);
                    let sum = g.node("Add", &[&sum, &eps], &[]);
                    let norm = g.node("Sqrt", &[&sum], &[]);
                    let unit = g.node("Div", &[&q, &norm], &[]);
                    g.output(&unit, "quaternion", 4);
                }
                if compact {
                    fused.push(qf);
                }
            }
        }
        if let Some((fc, out)) = &self.fusion {
            let refs: Vec<&str> = fused.iter().map(String::as_str).collect();
            let cat = g.concat(&refs);
            let h = onnx_linear(g, &cat, fc, "fusion.fc");
            let h = g.relu(&h, "fusion.fc");
            let y = onnx_linear(g, &h, out, "fusion.out");
            g.output(&y, "global", out.ws.size()[0]);
        }
    }
}

/// A parameter's values, row-major fp32 (whatever its strides or device).
pub(crate) fn tensor_values(t: &Tensor) -> Vec<f32> {
    let flat = t.detach().to_device(tch::Device::Cpu).to_kind(Kind::Float).contiguous().flatten(0, -1);
    Vec::<f32>::try_from(&flat).expect("fp32 values")
}

/// A conv's weight shape `[O, I, k, k]`, its weights (row-major) and its bias.
fn conv_values(c: &nn::Conv2D) -> (Vec<i64>, Vec<f32>, Vec<f32>) {
    (c.ws.size(), tensor_values(&c.ws), tensor_values(c.bs.as_ref().expect("convs have biases")))
}

/// A conv block (conv, ReLU, 2x2 max-pool) of `x` with `c`'s parameters ([`GraphBuilder::conv_block`]).
pub(crate) fn onnx_block(g: &mut GraphBuilder, x: &str, c: &nn::Conv2D, name: &str, padding: i64) -> String {
    let (dims, w, b) = conv_values(c);
    g.conv_block(x, name, &dims, &w, &b, padding)
}

pub(crate) fn onnx_linear(g: &mut GraphBuilder, x: &str, l: &nn::Linear, name: &str) -> String {
    let bias = tensor_values(l.bs.as_ref().expect("linears have biases"));
    g.gemm(x, name, &l.ws.size(), &tensor_values(&l.ws), &bias)
}

fn onnx_hidden(g: &mut GraphBuilder, x: &str, h: &Hidden, name: &str) -> String {
    let fc1 = format!("{name}.fc1");
    let y = onnx_linear(g, x, &h.fc1, &fc1);
    let y = g.relu(&y, &fc1);
    let fc2 = format!("{name}.fc2");
    let y = onnx_linear(g, &y, &h.fc2, &fc2);
    g.relu(&y, &fc2)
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

    /// channels_last strides as PyTorch gives them, one channel included (where a permutation
    /// alone keeps NCHW strides), and the values unchanged; after `set_precision(Bf16)` every
    /// conv weight has them, the first conv's one input channel too.
    #[test]
    fn channels_last_strides_hold_for_one_channel() {
        for (c, want) in [(1, [16, 1, 4, 1]), (3, [48, 1, 12, 3])] {
            let t = Tensor::rand([2, c, 4, 4], (KIND, Device::Cpu));
            let l = channels_last(&t);
            assert_eq!(l.stride(), want, "{c} channel(s)");
            assert_eq!(l.size(), t.size());
            assert!(l.equal(&t));
        }
        let c = RunConfig::preset(Preset::Tiny);
        let vs = nn::VarStore::new(Device::Cpu);
        let mut net = TreeNet::new(&vs.root(), &c.model).unwrap();
        net.set_precision(Precision::Bf16, ConvLayout::Auto, Device::Cpu);
        for conv in net.blocks.iter().flatten().chain(&net.leaf_convs) {
            let [o, i, h, w] = conv.ws.size()[..] else { unreachable!() };
            assert_eq!(conv.ws.stride(), [h * w * i, 1, w * i, i], "weight {:?}", [o, i, h, w]);
        }
    }

    /// fp32 in channels_last (the CPU's `auto`) gives NCHW's outputs up to rounding, with the
    /// weights' values unchanged; `nchw` keeps NCHW strides.
    #[test]
    fn fp32_channels_last_computes_what_nchw_does() {
        let c = RunConfig::preset(Preset::Tiny);
        let vs = nn::VarStore::new(Device::Cpu);
        let mut net = TreeNet::new(&vs.root(), &c.model).unwrap();
        let s = c.model.input_size as i64;
        let x = Tensor::rand([3, 1, s, s], (KIND, Device::Cpu));
        net.set_precision(Precision::Fp32, ConvLayout::Nchw, Device::Cpu);
        let first = &net.blocks[0][0].ws;
        assert_eq!(first.stride(), [9, 9, 3, 1], "NCHW strides of the first 1-channel weight");
        let nchw = net.forward(&x, false).global.unwrap();
        net.set_precision(Precision::Fp32, ConvLayout::Auto, Device::Cpu);
        for conv in net.blocks.iter().flatten() {
            let [_, i, h, w] = conv.ws.size()[..] else { unreachable!() };
            assert_eq!(conv.ws.stride(), [h * w * i, 1, w * i, i]);
        }
        let cl = net.forward(&x, false).global.unwrap();
        let diff = (&cl - &nchw).abs().max().double_value(&[]);
        assert!(diff < 1e-4, "channels_last differs from NCHW by {diff}");
        assert_eq!(ConvLayout::Auto.resolve(Device::Cpu), ConvLayout::ChannelsLast);
        assert_eq!(ConvLayout::Nchw.resolve(Device::Cpu), ConvLayout::Nchw);
        assert_eq!(ConvLayout::Auto.resolve(Device::Cuda(0)), ConvLayout::Nchw);
        assert_eq!("channels_last".parse::<ConvLayout>().unwrap(), ConvLayout::ChannelsLast);
        assert!("nhwc".parse::<ConvLayout>().is_err());
    }

    /// The fused first block (fp32, channels_last, CPU: what `auto` trains with there) gives
    /// libtorch's outputs and every parameter's gradient up to float rounding, through
    /// [`Outputs::backward`]; it is off in NCHW and bf16.
    #[test]
    fn the_fused_first_block_trains_as_libtorchs_does() {
        let c = RunConfig::preset(Preset::Cpu);
        let vs = nn::VarStore::new(Device::Cpu);
        let mut net = TreeNet::new(&vs.root(), &c.model).unwrap();
        let s = c.model.input_size as i64;
        let x = Tensor::rand([2, 1, s, s], (KIND, Device::Cpu));
        let _ = x.narrow(2, 0, s / 3).fill_(1.0); // a flat background: ties in the pool windows
        let mut named: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        let first = named.iter().position(|(n, _)| n == "tree.root.0.weight").expect("the first conv");
        let params: Vec<Tensor> = named.into_iter().map(|(_, t)| t).collect();
        let pass = |net: &TreeNet| {
            crate::optimizer::Sgd::zero_grad(&params);
            let out = net.forward(&x, false);
            let g = out.global.as_ref().unwrap();
            let objective = (g * g).sum(Kind::Float) + out.quaternion.as_ref().unwrap().sum(Kind::Float);
            out.backward(&objective);
            // Parameters the objective does not reach (the local heads) have no gradient.
            let grads: Vec<Option<Tensor>> =
                params.iter().map(|p| Some(p.grad()).filter(Tensor::defined).map(|g| g.copy())).collect();
            (g.detach(), grads, out.first_block.is_some())
        };
        net.set_precision(Precision::Fp32, ConvLayout::Auto, Device::Cpu);
        let (fused, fused_grads, was_fused) = pass(&net);
        assert!(was_fused, "the cpu preset's first block runs fused in fp32 channels_last");
        net.set_fused_first_block(false);
        let (plain, plain_grads, was_fused) = pass(&net);
        assert!(!was_fused);
        let diff = (&fused - &plain).abs().max().double_value(&[]);
        assert!(diff < 1e-5, "outputs differ by {diff}");
        assert_eq!(fused_grads.iter().flatten().count(), plain_grads.iter().flatten().count());
        assert!(fused_grads[first].is_some() && plain_grads[first].is_some(), "the first conv's weight");
        for (a, b) in
            fused_grads.iter().zip(&plain_grads).filter_map(|(a, b)| Some((a.as_ref()?, b.as_ref()?)))
        {
            let scale = b.abs().max().double_value(&[]).max(1e-6);
            let diff = (a - b).abs().max().double_value(&[]) / scale;
            assert!(diff < 1e-3, "a gradient {:?} differs by {diff} of its largest value", b.size());
        }
        for (precision, layout) in [(Precision::Fp32, ConvLayout::Nchw), (Precision::Bf16, ConvLayout::Auto)]
        {
            net.set_precision(precision, layout, Device::Cpu);
            assert!(net.forward(&x, false).first_block.is_none(), "{precision:?} {layout:?}");
        }
    }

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

    /// The paper's palm heads: two hidden layers to the quaternion and a global head of two
    /// more into the fusion; the compact head's one layer feeds both. Either way the fusion
    /// reads one hidden vector per part.
    #[test]
    fn the_palm_heads_are_the_ones_configured() {
        let names = |palm_head| {
            let mut c = RunConfig::preset(Preset::Tiny).with_variant(Variant::M4Fusion).unwrap();
            c.model.palm_head = palm_head;
            let vs = nn::VarStore::new(Device::Cpu);
            let net = TreeNet::new(&vs.root(), &c.model).unwrap();
            let mut names: Vec<String> =
                vs.variables().into_keys().filter(|n| n.starts_with("heads.palm.")).collect();
            names.sort();
            let h = c.model.hidden;
            assert_eq!(vs.variables()["fusion.fc.weight"].size(), [c.model.fusion_hidden, 6 * h]);
            let s = c.model.input_size as i64;
            let out = net.forward(&Tensor::rand([2, 1, s, s], (KIND, Device::Cpu)), false);
            let q = out.quaternion.unwrap();
            assert_eq!(q.size(), [2, 4]);
            let norm = q.square().sum(Kind::Float).double_value(&[]);
            assert!((norm - 2.0).abs() < 1e-5, "unit quaternions: {norm}");
            names
        };
        let compact = names(PalmHead::Compact);
        assert_eq!(
            compact,
            [
                "heads.palm.quat1.bias",
                "heads.palm.quat1.weight",
                "heads.palm.quat2.bias",
                "heads.palm.quat2.weight"
            ]
        );
        let paper = names(PalmHead::Paper);
        let want: Vec<String> = ["global.fc1", "global.fc2", "quat.fc1", "quat.fc2", "quat2"]
            .iter()
            .flat_map(|l| [format!("heads.palm.{l}.bias"), format!("heads.palm.{l}.weight")])
            .collect();
        assert_eq!(paper, want);
    }
}
