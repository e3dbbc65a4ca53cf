//! A small ONNX writer: the protobuf messages of an inference graph (ModelProto, GraphProto,
//! NodeProto, TensorProto, ValueInfoProto; field numbers from onnx.proto, IR version 8, opset
//! [`OPSET`]) encoded by hand, so that exporting needs neither protoc nor a Python toolchain.
//! [`GraphBuilder`] collects nodes and fp32 initializers; `TreeNet::onnx_graph` walks the
//! network into one (network.rs, beside the forward pass it mirrors).

/// The ONNX operator set the graphs use (Conv, Relu, MaxPool, Flatten, Gemm, Concat, Mul,
/// ReduceSum with axes as an input, Add, Sqrt, Div).
pub const OPSET: i64 = 17;
/// ONNX IR version 8 (opsets up to 17+).
const IR_VERSION: i64 = 8;
/// TensorProto.DataType.FLOAT.
const FLOAT: i64 = 1;
/// TensorProto.DataType.INT64.
const INT64: i64 = 7;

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
    /// A fixed 32-bit float field (wire type 5).
    fn float(&mut self, field: u32, v: f32) -> &mut Self {
        self.varint((u64::from(field) << 3) | 5);
        self.0.extend_from_slice(&v.to_le_bytes());
        self
    }
}

/// A node attribute (AttributeProto).
#[derive(Debug, Clone)]
pub enum Attribute {
    /// An integer (type INT).
    Int(&'static str, i64),
    /// A list of integers (type INTS).
    Ints(&'static str, Vec<i64>),
    /// A float (type FLOAT).
    Float(&'static str, f32),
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
            Attribute::Float(name, v) => {
                m.str(1, name).float(2, *v).int(20, 1);
            }
        }
        m
    }
}

/// An inference graph under construction: nodes in execution order, named initializers.
#[derive(Debug, Default)]
pub struct GraphBuilder {
    nodes: Vec<Message>,
    initializers: Vec<Message>,
    outputs: Vec<(String, i64)>,
    input: Option<(String, [i64; 3])>,
    counter: usize,
}

impl std::fmt::Debug for Message {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Message({} bytes)", self.0.len())
    }
}

impl GraphBuilder {
    /// The graph's input: fp32 `[batch, c, h, w]` with a symbolic batch dimension.
    pub fn input(&mut self, name: &str, chw: [i64; 3]) -> String {
        self.input = Some((name.to_string(), chw));
        name.to_string()
    }

    /// An fp32 initializer of `dims` holding `values` (row-major).
    pub fn weight(&mut self, name: &str, dims: &[i64], values: &[f32]) -> String {
        assert_eq!(dims.iter().product::<i64>() as usize, values.len(), "{name}: dims and values");
        let mut t = Message::default();
        for &d in dims {
            t.int(1, d);
        }
        t.int(2, FLOAT).str(8, name);
        let raw: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        t.bytes(9, &raw);
        self.initializers.push(t);
        name.to_string()
    }

    /// An int64 initializer (shapes, axes).
    pub fn int64s(&mut self, name: &str, values: &[i64]) -> String {
        let mut t = Message::default();
        t.int(1, values.len() as i64).int(2, INT64).str(8, name);
        let raw: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        t.bytes(9, &raw);
        self.initializers.push(t);
        name.to_string()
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
        let mut n = Message::default();
        n.str(1, value).str(2, name).str(3, name).str(4, "Identity");
        self.nodes.push(n);
        self.outputs.push((name.to_string(), width));
    }

    /// The serialized ModelProto.
    pub fn finish(self, producer: &str, doc: &str) -> Vec<u8> {
        let value_info = |name: &str, dims: &[Dim]| {
            let mut shape = Message::default();
            for d in dims {
                let mut dim = Message::default();
                match d {
                    Dim::Batch => dim.str(2, "batch"),
                    Dim::Fixed(v) => dim.int(1, *v),
                };
                shape.message(1, &dim);
            }
            let mut tensor = Message::default();
            tensor.int(1, FLOAT).message(2, &shape);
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
        g.message(11, &value_info(&name, &[Dim::Batch, Dim::Fixed(c), Dim::Fixed(h), Dim::Fixed(w)]));
        for (name, width) in &self.outputs {
            g.message(12, &value_info(name, &[Dim::Batch, Dim::Fixed(*width)]));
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
