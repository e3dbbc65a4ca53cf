//! A small ONNX writer: the protobuf messages of an inference graph (ModelProto, GraphProto,
//! NodeProto, TensorProto, ValueInfoProto; field numbers from onnx.proto, IR version 8, opset
//! [`OPSET`]) encoded by hand, so that exporting needs neither protoc nor a Python toolchain.
//! [`GraphBuilder`] collects nodes and initializers through layer-level calls (conv, gemm,
//! activation, pass-through ops, concat); `TreeNet::onnx_graph` walks the network into one
//! (network.rs, beside the forward pass it mirrors). The same walk gives three graphs
//! ([`Mode`]): fp32; fp32 with every activation also a graph output (calibration); and int8
//! static quantisation in ONNX's QDQ form (uint8 activations with calibrated scales, int8
//! per-output-channel weights, int32 biases), which ONNX Runtime fuses into integer kernels
//! (QLinearConv, QGemm, uint8 MaxPool).

/// The ONNX operator set the graphs use (Conv, Relu, MaxPool, Flatten, Gemm, Concat, Mul,
/// ReduceSum with axes as an input, Add, Sqrt, Div; QuantizeLinear and DequantizeLinear with
/// per-axis scales).
pub const OPSET: i64 = 17;
/// ONNX IR version 8 (opsets up to 17+).
const IR_VERSION: i64 = 8;
/// TensorProto.DataType.FLOAT.
const FLOAT: i64 = 1;
/// TensorProto.DataType.INT64.
const INT64: i64 = 7;
/// TensorProto.DataType.UINT8.
const UINT8: i64 = 2;
/// TensorProto.DataType.INT8.
const INT8: i64 = 3;
/// TensorProto.DataType.INT32.
const INT32: i64 = 6;

/// The range of one activation, measured on calibration crops (network input units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    /// Smallest value seen.
    pub min: f32,
    /// Largest value seen.
    pub max: f32,
}

/// Which graph a walk builds.
#[derive(Debug, Clone, Default)]
pub enum Mode {
    /// fp32 throughout.
    #[default]
    Float,
    /// fp32, and every quantisable activation (each conv/gemm + ReLU output; the first block's
    /// after its pool) is also a graph output named `calib.<layer>`, for [`Mode::Int8`]'s ranges.
    Calibrate,
    /// int8 QDQ with the activations' ranges by layer name; the graph input and the block that
    /// reads it stay fp32 ([`GraphBuilder::conv_block`]).
    Int8(std::collections::HashMap<String, Range>),
}

/// uint8 quantisation of one activation: `x = scale (q - zero)`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct QParams {
    scale: f32,
    zero: u8,
    /// The calibrated range it was made from, widened to include 0: what a concatenation
    /// requantises to, rather than the nominal `scale`-wide range, which for an activation that
    /// is 0 on every calibration crop is an arbitrary 0..255.
    range: Range,
}

impl QParams {
    /// Asymmetric uint8 over `r` widened to include 0 (so that 0 is exact). An empty range (a
    /// ReLU that never fires on the calibration crops) takes scale 1: its zeros stay exact, and
    /// the bias of a layer reading it keeps an int32 scale that does not overflow.
    fn of(r: Range) -> Self {
        let (lo, hi) = (r.min.min(0.0), r.max.max(0.0));
        let scale = if hi > lo { (hi - lo) / 255.0 } else { 1.0 };
        Self { scale, zero: (-lo / scale).round().clamp(0.0, 255.0) as u8, range: Range { min: lo, max: hi } }
    }
}

/// Protobuf wire encoding: varints and length-delimited fields.
#[derive(Default)]
struct Message(Vec<u8>);

impl Message {
    fn varint(&mut self, mut v: u64) {
        while v >= 0x80 {
            self.0.push((v as u8) | 0x80);
            v >>= 7;
        }
        self.0.push(v as u8);
    }
    /// A varint field (wire type 0); negative values as two's complement, as int64 is.
    fn int(&mut self, field: u32, v: i64) -> &mut Self {
        self.varint(u64::from(field) << 3);
        self.varint(v as u64);
        self
    }
    /// A length-delimited field (wire type 2): bytes, a string or a nested message.
    fn bytes(&mut self, field: u32, b: &[u8]) -> &mut Self {
        self.varint((u64::from(field) << 3) | 2);
        self.varint(b.len() as u64);
        self.0.extend_from_slice(b);
        self
    }
    fn str(&mut self, field: u32, s: &str) -> &mut Self {
        self.bytes(field, s.as_bytes())
    }
    fn message(&mut self, field: u32, m: &Message) -> &mut Self {
        self.bytes(field, &m.0)
    }
}

/// A node attribute (AttributeProto).
#[derive(Debug, Clone)]
pub enum Attribute {
    /// An integer (type INT).
    Int(&'static str, i64),
    /// A list of integers (type INTS).
    Ints(&'static str, Vec<i64>),
}

impl Attribute {
    fn encode(&self) -> Message {
        let mut m = Message::default();
        match self {
            Attribute::Int(name, v) => {
                m.str(1, name).int(3, *v).int(20, 2);
            }
            Attribute::Ints(name, v) => {
                m.str(1, name);
                for &x in v {
                    m.int(8, x);
                }
                m.int(20, 7);
            }
        }
        m
    }
}

/// An inference graph under construction: nodes in execution order, named initializers.
#[derive(Debug, Default)]
pub struct GraphBuilder {
    mode: Mode,
    nodes: Vec<Message>,
    initializers: Vec<Message>,
    outputs: Vec<(String, Option<i64>)>,
    input: Option<(String, [i64; 3])>,
    counter: usize,
    /// The quantisation of values that come out of a DequantizeLinear (int8 mode).
    quantised: std::collections::HashMap<String, QParams>,
}

impl std::fmt::Debug for Message {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Message({} bytes)", self.0.len())
    }
}

impl GraphBuilder {
    /// A builder of the graph `mode` asks for.
    pub fn new(mode: Mode) -> Self {
        Self { mode, ..Self::default() }
    }

    /// The graph's input: fp32 `[batch, c, h, w]` with a symbolic batch dimension. It stays
    /// fp32 in int8 mode too: the block that reads it convolves in fp32 ([`Self::conv_block`]).
    pub fn input(&mut self, name: &str, chw: [i64; 3]) -> String {
        self.input = Some((name.to_string(), chw));
        name.to_string()
    }

    /// Whether `x` is the graph's input.
    fn is_input(&self, x: &str) -> bool {
        self.input.as_ref().is_some_and(|(name, _)| name == x)
    }

    /// `x` as the rest of the graph sees an activation of `layer`: itself (fp32), itself and a
    /// calibration output, or quantised and dequantised with the layer's calibrated range.
    fn observe(&mut self, x: &str, layer: &str) -> String {
        match &self.mode {
            Mode::Float => x.to_string(),
            Mode::Calibrate => {
                self.output_any(x, &format!("calib.{layer}"));
                x.to_string()
            }
            Mode::Int8(ranges) => {
                let r = *ranges.get(layer).unwrap_or_else(|| panic!("no calibrated range for {layer}"));
                self.qdq(x, QParams::of(r))
            }
        }
    }

    /// QuantizeLinear then DequantizeLinear of `x` with `q` (uint8).
    fn qdq(&mut self, x: &str, q: QParams) -> String {
        self.counter += 1;
        let k = self.counter;
        let scale = self.weight(&format!("q{k}.scale"), &[], &[q.scale]);
        let zero = self.raw(&format!("q{k}.zero"), &[], UINT8, &[q.zero]);
        let xq = self.node("QuantizeLinear", &[x, &scale, &zero], &[]);
        let xd = self.node("DequantizeLinear", &[&xq, &scale, &zero], &[]);
        self.quantised.insert(xd.clone(), q);
        xd
    }

    /// A conv (stride 1, `padding` px per side) of `x` with weights `w` (`dims` `[O, I, k, k]`)
    /// and bias `b`, named `layer` (its parameters `<layer>.weight`, `<layer>.bias`). In int8
    /// mode the weights are int8 per output channel and the bias int32 at the input's scale
    /// times the weights'.
    pub fn conv(&mut self, x: &str, layer: &str, dims: &[i64], w: &[f32], b: &[f32], padding: i64) -> String {
        let (wn, bn) = self.layer_params(x, layer, dims, w, b);
        let attrs = [
            Attribute::Ints("kernel_shape", dims[2..].to_vec()),
            Attribute::Ints("pads", vec![padding; 4]),
            Attribute::Ints("strides", vec![1, 1]),
        ];
        self.node("Conv", &[x, &wn, &bn], &attrs)
    }

    /// A fully connected layer `x W^T + b` (`dims` `[O, I]`), named `layer`.
    pub fn gemm(&mut self, x: &str, layer: &str, dims: &[i64], w: &[f32], b: &[f32]) -> String {
        let (wn, bn) = self.layer_params(x, layer, dims, w, b);
        self.node("Gemm", &[x, &wn, &bn], &[Attribute::Int("transB", 1)])
    }

    /// The weight and bias inputs of a conv or gemm: fp32 initializers, or their int8/int32
    /// quantisations behind DequantizeLinear nodes.
    fn layer_params(&mut self, x: &str, layer: &str, dims: &[i64], w: &[f32], b: &[f32]) -> (String, String) {
        let (wname, bname) = (format!("{layer}.weight"), format!("{layer}.bias"));
        let fp32 = |g: &mut Self| (g.weight(&wname, dims, w), g.weight(&bname, &[dims[0]], b));
        let Mode::Int8(_) = self.mode else { return fp32(self) };
        // The layer reading the graph's input computes in fp32 ([`Self::conv_block`]).
        if self.is_input(x) {
            return fp32(self);
        }
        let xq = *self.quantised.get(x).unwrap_or_else(|| panic!("{layer}: its input is not quantised"));
        let (o, per) = (dims[0] as usize, w.len() / dims[0] as usize);
        let scales: Vec<f32> = w
            .chunks_exact(per)
            .map(|c| {
                let m = c.iter().fold(0.0f32, |m, v| m.max(v.abs()));
                if m > 0.0 { m / 127.0 } else { 1.0 }
            })
            .collect();
        let wq: Vec<u8> = w
            .chunks_exact(per)
            .zip(&scales)
            .flat_map(|(c, s)| c.iter().map(move |v| (v / s).round().clamp(-127.0, 127.0) as i8 as u8))
            .collect();
        let bscales: Vec<f32> = scales.iter().map(|s| s * xq.scale).collect();
        let bq: Vec<u8> =
            b.iter().zip(&bscales).flat_map(|(v, s)| ((v / s).round() as i32).to_le_bytes()).collect();
        let ws = self.weight(&format!("{wname}.scale"), &[o as i64], &scales);
        let wz = self.raw(&format!("{wname}.zero"), &[o as i64], INT8, &vec![0u8; o]);
        let wi = self.raw(&format!("{wname}.int8"), dims, INT8, &wq);
        let bs = self.weight(&format!("{bname}.scale"), &[o as i64], &bscales);
        let bz = self.raw(&format!("{bname}.zero"), &[o as i64], INT32, &vec![0u8; 4 * o]);
        let bi = self.raw(&format!("{bname}.int32"), &[o as i64], INT32, &bq);
        let axis = [Attribute::Int("axis", 0)];
        let wd = self.node("DequantizeLinear", &[&wi, &ws, &wz], &axis);
        let bd = self.node("DequantizeLinear", &[&bi, &bs, &bz], &axis);
        (wd, bd)
    }

    /// A conv block of `x` (paper section 3.1: a conv of `padding` px per side, ReLU, 2x2
    /// max-pool), its parameters as [`Self::conv`]'s. In int8 mode a block reading a quantised
    /// activation convolves in int8 and quantises its ReLU output, which ONNX Runtime fuses into
    /// one QLinearConv before a uint8 pool. The block reading the graph's fp32 input convolves
    /// and pools in fp32 and quantises the pool's output: its one input channel makes an int8
    /// GEMM of K = 9, slower than fp32's (788 against 262 us on the paper preset, AVX2), and the
    /// input keeps its precision. ONNX Runtime must then not move that quantisation before the
    /// pool (its NCHW uint8 pool takes 2.2 ms): sessions disable `QDQPropagationTransformer`
    /// (`onnx_engine`; docs/training.md, "The first conv in fp32").
    pub fn conv_block(
        &mut self,
        x: &str,
        layer: &str,
        dims: &[i64],
        w: &[f32],
        b: &[f32],
        padding: i64,
    ) -> String {
        let pool = [Attribute::Ints("kernel_shape", vec![2, 2]), Attribute::Ints("strides", vec![2, 2])];
        let reads_input = self.is_input(x);
        let y = self.conv(x, layer, dims, w, b, padding);
        if reads_input {
            let r = self.node("Relu", &[&y], &[]);
            let p = self.node("MaxPool", &[&r], &pool);
            self.observe(&p, layer)
        } else {
            let r = self.relu(&y, layer);
            self.pass("MaxPool", &r, &pool)
        }
    }

    /// A leaf's feature vector (section 3.1): a conv whose kernel covers the whole map `x`
    /// (`dims` `[O, I, k, k]` on a `k`x`k` map, no padding), ReLU, flattened to `[batch, O]`.
    /// fp32 keeps it a Conv, whose NCHWc kernel reads the weights faster than ONNX Runtime's
    /// GEMV; int8 makes it a Gemm over the flattened map (the same products, weights
    /// `[O, I k k]` in the same order), as QGemm 1.7x faster than QLinearConv (docs/training.md,
    /// "The leaves' feature layers in int8").
    pub fn map_conv(&mut self, x: &str, layer: &str, dims: &[i64], w: &[f32], b: &[f32]) -> String {
        let flatten = [Attribute::Int("axis", 1)];
        if let Mode::Int8(_) = self.mode {
            let x = self.pass("Flatten", x, &flatten);
            let y = self.gemm(&x, layer, &[dims[0], dims[1] * dims[2] * dims[3]], w, b);
            self.relu(&y, layer)
        } else {
            let y = self.conv(x, layer, dims, w, b, 0);
            let y = self.relu(&y, layer);
            self.pass("Flatten", &y, &flatten)
        }
    }

    /// ReLU of `y`, the output of `layer`, observed as that layer's activation.
    pub fn relu(&mut self, y: &str, layer: &str) -> String {
        let r = self.node("Relu", &[y], &[]);
        self.observe(&r, layer)
    }

    /// An op that only moves or selects values (MaxPool, Flatten): in int8 mode its output keeps
    /// its input's quantisation, so that ONNX Runtime runs it on uint8.
    pub fn pass(&mut self, op: &str, x: &str, attributes: &[Attribute]) -> String {
        let y = self.node(op, &[x], attributes);
        match self.quantised.get(x).copied() {
            Some(q) => self.qdq(&y, q),
            None => y,
        }
    }

    /// Concatenation along the features (axis 1); in int8 mode requantised to the widest input
    /// range.
    pub fn concat(&mut self, xs: &[&str]) -> String {
        let y = self.node("Concat", xs, &[Attribute::Int("axis", 1)]);
        let qs: Vec<QParams> = xs.iter().filter_map(|x| self.quantised.get(*x).copied()).collect();
        if qs.len() != xs.len() || qs.is_empty() {
            return y;
        }
        // The inputs' calibrated ranges: one input that never fires must not widen the others'
        // (its nominal scale-1 range made a 40,000-step network's int8 pose 104 mm off).
        let max = qs.iter().map(|q| q.range.max).fold(0.0, f32::max);
        let min = qs.iter().map(|q| q.range.min).fold(0.0, f32::min);
        self.qdq(&y, QParams::of(Range { min, max }))
    }

    /// An initializer of `dims` and element type `data_type` holding `raw` (little-endian).
    fn raw(&mut self, name: &str, dims: &[i64], data_type: i64, raw: &[u8]) -> String {
        let mut t = Message::default();
        for &d in dims {
            t.int(1, d);
        }
        t.int(2, data_type).str(8, name).bytes(9, raw);
        self.initializers.push(t);
        name.to_string()
    }

    /// An fp32 initializer of `dims` holding `values` (row-major).
    pub fn weight(&mut self, name: &str, dims: &[i64], values: &[f32]) -> String {
        assert_eq!(dims.iter().product::<i64>() as usize, values.len(), "{name}: dims and values");
        let raw: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.raw(name, dims, FLOAT, &raw)
    }

    /// An int64 initializer (shapes, axes).
    pub fn int64s(&mut self, name: &str, values: &[i64]) -> String {
        let raw: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.raw(name, &[values.len() as i64], INT64, &raw)
    }

    /// A node `op(inputs) -> one output` with `attributes`; returns the output's name.
    pub fn node(&mut self, op: &str, inputs: &[&str], attributes: &[Attribute]) -> String {
        self.counter += 1;
        let out = format!("{}_{}", op.to_lowercase(), self.counter);
        let mut n = Message::default();
        for i in inputs {
            n.str(1, i);
        }
        n.str(2, &out).str(3, &out).str(4, op);
        for a in attributes {
            n.message(5, &a.encode());
        }
        self.nodes.push(n);
        out
    }

    /// Marks `value` as the graph output `name` (fp32 `[batch, width]`), through an Identity
    /// node so that the output has its stable name.
    pub fn output(&mut self, value: &str, name: &str, width: i64) {
        self.identity(value, name);
        self.outputs.push((name.to_string(), Some(width)));
    }

    /// An fp32 graph output of any shape.
    fn output_any(&mut self, value: &str, name: &str) {
        self.identity(value, name);
        self.outputs.push((name.to_string(), None));
    }

    fn identity(&mut self, value: &str, name: &str) {
        let mut n = Message::default();
        n.str(1, value).str(2, name).str(3, name).str(4, "Identity");
        self.nodes.push(n);
    }

    /// The serialized ModelProto.
    pub fn finish(self, producer: &str, doc: &str) -> Vec<u8> {
        let value_info = |name: &str, dims: Option<&[Dim]>| {
            let mut tensor = Message::default();
            tensor.int(1, FLOAT);
            if let Some(dims) = dims {
                let mut shape = Message::default();
                for d in dims {
                    let mut dim = Message::default();
                    match d {
                        Dim::Batch => dim.str(2, "batch"),
                        Dim::Fixed(v) => dim.int(1, *v),
                    };
                    shape.message(1, &dim);
                }
                tensor.message(2, &shape);
            }
            let mut ty = Message::default();
            ty.message(1, &tensor);
            let mut vi = Message::default();
            vi.str(1, name).message(2, &ty);
            vi
        };
        let mut g = Message::default();
        for n in &self.nodes {
            g.message(1, n);
        }
        g.str(2, "handtree");
        for t in &self.initializers {
            g.message(5, t);
        }
        let (name, [c, h, w]) = self.input.expect("the graph has an input");
        g.message(11, &value_info(&name, Some(&[Dim::Batch, Dim::Fixed(c), Dim::Fixed(h), Dim::Fixed(w)])));
        for (name, width) in &self.outputs {
            let dims = width.map(|w| [Dim::Batch, Dim::Fixed(w)]);
            g.message(12, &value_info(name, dims.as_ref().map(|d| d.as_slice())));
        }
        let mut opset = Message::default();
        opset.str(1, "").int(2, OPSET);
        let mut m = Message::default();
        m.int(1, IR_VERSION).str(2, producer).str(3, env!("CARGO_PKG_VERSION")).str(6, doc);
        m.message(7, &g).message(8, &opset);
        m.0
    }
}

enum Dim {
    Batch,
    Fixed(i64),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn varints_and_fields_follow_the_protobuf_wire_format() {
        let mut m = Message::default();
        m.int(1, 300); // tag 0x08, varint 300 = ac 02
        m.str(2, "hi"); // tag 0x12, length 2
        m.int(3, -1); // ten bytes of two's complement
        assert_eq!(&m.0[..5], &[0x08, 0xac, 0x02, 0x12, 0x02]);
        assert_eq!(&m.0[5..7], b"hi");
        assert_eq!(m.0[7], 0x18);
        assert_eq!(&m.0[8..], &[0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01]);
    }
}
