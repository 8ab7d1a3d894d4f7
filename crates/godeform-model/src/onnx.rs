//! ONNX model files (protobuf), read as far as running a convolutional network of plain
//! operators needs: the graph's nodes in order, their attributes, and the initialiser and
//! constant tensors (float and int64, inline or raw little-endian). External data,
//! subgraphs and sparse tensors are refused. The messages are the `onnx.proto3` ones,
//! field numbers included; fields not listed are skipped.

use std::collections::HashMap;
use std::path::Path;

use prost::Message;

use crate::error::{Error, Result};

/// `ModelProto`.
#[derive(Clone, PartialEq, Message)]
pub(crate) struct ModelProto {
    #[prost(int64, tag = "1")]
    ir_version: i64,
    #[prost(message, optional, tag = "7")]
    graph: Option<GraphProto>,
    #[prost(message, repeated, tag = "8")]
    opset_import: Vec<OperatorSetId>,
}

/// `OperatorSetIdProto`.
#[derive(Clone, PartialEq, Message)]
pub(crate) struct OperatorSetId {
    #[prost(string, tag = "1")]
    domain: String,
    #[prost(int64, tag = "2")]
    version: i64,
}

/// `GraphProto`.
#[derive(Clone, PartialEq, Message)]
pub(crate) struct GraphProto {
    #[prost(message, repeated, tag = "1")]
    node: Vec<NodeProto>,
    #[prost(message, repeated, tag = "5")]
    initializer: Vec<TensorProto>,
    #[prost(message, repeated, tag = "11")]
    input: Vec<ValueInfo>,
    #[prost(message, repeated, tag = "12")]
    output: Vec<ValueInfo>,
}

/// `ValueInfoProto`, with the tensor type's shape.
#[derive(Clone, PartialEq, Message)]
pub(crate) struct ValueInfo {
    #[prost(string, tag = "1")]
    name: String,
    #[prost(message, optional, tag = "2")]
    r#type: Option<TypeProto>,
}

/// `TypeProto` (its `tensor_type` only).
#[derive(Clone, PartialEq, Message)]
pub(crate) struct TypeProto {
    #[prost(message, optional, tag = "1")]
    tensor_type: Option<TensorType>,
}

/// `TypeProto.Tensor`.
#[derive(Clone, PartialEq, Message)]
pub(crate) struct TensorType {
    #[prost(int32, tag = "1")]
    elem_type: i32,
    #[prost(message, optional, tag = "2")]
    shape: Option<TensorShape>,
}

/// `TensorShapeProto`.
#[derive(Clone, PartialEq, Message)]
pub(crate) struct TensorShape {
    #[prost(message, repeated, tag = "1")]
    dim: Vec<Dimension>,
}

/// `TensorShapeProto.Dimension`: a value, or a name (`dim_param`) when symbolic.
#[derive(Clone, PartialEq, Message)]
pub(crate) struct Dimension {
    #[prost(int64, optional, tag = "1")]
    dim_value: Option<i64>,
    #[prost(string, optional, tag = "2")]
    dim_param: Option<String>,
}

/// `NodeProto`.
#[derive(Clone, PartialEq, Message)]
pub(crate) struct NodeProto {
    #[prost(string, repeated, tag = "1")]
    input: Vec<String>,
    #[prost(string, repeated, tag = "2")]
    output: Vec<String>,
    #[prost(string, tag = "3")]
    name: String,
    #[prost(string, tag = "4")]
    op_type: String,
    #[prost(message, repeated, tag = "5")]
    attribute: Vec<AttributeProto>,
    #[prost(string, tag = "7")]
    domain: String,
}

/// `AttributeProto` (graphs and sparse tensors left out: refused where used).
#[derive(Clone, PartialEq, Message)]
pub(crate) struct AttributeProto {
    #[prost(string, tag = "1")]
    name: String,
    #[prost(float, tag = "2")]
    f: f32,
    #[prost(int64, tag = "3")]
    i: i64,
    #[prost(bytes = "vec", tag = "4")]
    s: Vec<u8>,
    #[prost(message, optional, tag = "5")]
    t: Option<TensorProto>,
    #[prost(float, repeated, tag = "7")]
    floats: Vec<f32>,
    #[prost(int64, repeated, tag = "8")]
    ints: Vec<i64>,
    #[prost(int32, tag = "20")]
    r#type: i32,
}

/// `TensorProto`.
#[derive(Clone, PartialEq, Message)]
pub(crate) struct TensorProto {
    #[prost(int64, repeated, tag = "1")]
    dims: Vec<i64>,
    #[prost(int32, tag = "2")]
    data_type: i32,
    #[prost(float, repeated, tag = "4")]
    float_data: Vec<f32>,
    #[prost(int32, repeated, tag = "5")]
    int32_data: Vec<i32>,
    #[prost(int64, repeated, tag = "7")]
    int64_data: Vec<i64>,
    #[prost(string, tag = "8")]
    name: String,
    #[prost(bytes = "vec", tag = "9")]
    raw_data: Vec<u8>,
    #[prost(int32, tag = "14")]
    data_location: i32,
}

/// `TensorProto.DataType` codes read here.
const FLOAT: i32 = 1;
const INT32: i32 = 6;
const INT64: i32 = 7;

/// The values of a tensor in a model file.
#[derive(Clone, Debug, PartialEq)]
pub enum Data {
    /// `FLOAT`.
    Float(Vec<f32>),
    /// `INT64` (and `INT32`, widened).
    Int(Vec<i64>),
}

/// A tensor in a model file: its shape and values, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Constant {
    /// The dimensions (empty for a scalar).
    pub dims: Vec<usize>,
    /// `dims.iter().product()` values.
    pub data: Data,
}

/// An attribute's value.
#[derive(Clone, Debug, PartialEq)]
pub enum Attribute {
    /// `INT`.
    Int(i64),
    /// `FLOAT`.
    Float(f32),
    /// `STRING` (bytes as stored).
    Text(Vec<u8>),
    /// `INTS`.
    Ints(Vec<i64>),
    /// `FLOATS`.
    Floats(Vec<f32>),
    /// `TENSOR`.
    Tensor(Constant),
}

/// One operator application.
#[derive(Clone, Debug, PartialEq)]
pub struct Node {
    /// The node's name (for messages; may be empty).
    pub name: String,
    /// The operator, e.g. `"Conv"`.
    pub op: String,
    /// Value names read (an empty name is an omitted optional input).
    pub inputs: Vec<String>,
    /// Value names written.
    pub outputs: Vec<String>,
    /// Attributes by name.
    pub attributes: HashMap<String, Attribute>,
}

impl Node {
    /// The node for messages: its name, else its first output, and its operator.
    pub fn label(&self) -> String {
        let name = if self.name.is_empty() {
            self.outputs.first().map_or("?", String::as_str)
        } else {
            &self.name
        };
        format!("node {name} ({})", self.op)
    }
}

/// A graph input or output: its name and its dimensions (`None` where symbolic).
#[derive(Clone, Debug, PartialEq)]
pub struct Value {
    /// The value's name.
    pub name: String,
    /// Its dimensions, when the file states them.
    pub dims: Vec<Option<usize>>,
}

/// The graph of a model file.
#[derive(Clone, Debug, PartialEq)]
pub struct Graph {
    /// The default domain's operator-set version.
    pub opset: i64,
    /// Nodes in file order (ONNX stores them topologically sorted).
    pub nodes: Vec<Node>,
    /// Initialisers by name.
    pub initializers: HashMap<String, Constant>,
    /// Inputs that are not initialisers.
    pub inputs: Vec<Value>,
    /// Outputs.
    pub outputs: Vec<Value>,
}

/// The largest ONNX file read (the full U-2-Net is 176 MB).
pub const FILE_LIMIT: u64 = 1 << 30;

/// Reads the ONNX file at `path`: a regular file of at most [`FILE_LIMIT`] bytes.
pub fn read(path: &Path) -> Result<Graph> {
    let bytes = godeform_core::io::read_checked(path, "ONNX model", FILE_LIMIT, |_| Ok(()))?;
    parse(&bytes).map_err(|reason| Error::Weights {
        file: path.display().to_string(),
        reason,
    })
}

/// Parses the bytes of an ONNX file; the error says what is wrong.
pub fn parse(bytes: &[u8]) -> std::result::Result<Graph, String> {
    let model = ModelProto::decode(bytes).map_err(|e| format!("not an ONNX model: {e}"))?;
    let graph = model
        .graph
        .ok_or("an ONNX model without a graph (or not an ONNX file)")?;
    let opset = model
        .opset_import
        .iter()
        .find(|o| o.domain.is_empty() || o.domain == "ai.onnx")
        .map(|o| o.version)
        .ok_or("no operator set of the default domain is imported")?;
    let mut initializers = HashMap::new();
    for t in &graph.initializer {
        initializers.insert(t.name.clone(), constant(t)?);
    }
    let nodes = graph
        .node
        .iter()
        .map(|n| {
            if !(n.domain.is_empty() || n.domain == "ai.onnx") {
                return Err(format!(
                    "node {} uses the operator domain {:?}; only the default one is supported",
                    n.name, n.domain
                ));
            }
            let attributes = n
                .attribute
                .iter()
                .map(|a| Ok((a.name.clone(), attribute(a)?)))
                .collect::<std::result::Result<_, String>>()
                .map_err(|e| format!("node {}: {e}", n.name))?;
            Ok(Node {
                name: n.name.clone(),
                op: n.op_type.clone(),
                inputs: n.input.clone(),
                outputs: n.output.clone(),
                attributes,
            })
        })
        .collect::<std::result::Result<_, String>>()?;
    let value = |v: &ValueInfo| Value {
        name: v.name.clone(),
        dims: v
            .r#type
            .as_ref()
            .and_then(|t| t.tensor_type.as_ref())
            .and_then(|t| t.shape.as_ref())
            .map(|s| {
                s.dim
                    .iter()
                    .map(|d| d.dim_value.and_then(|v| usize::try_from(v).ok()))
                    .collect()
            })
            .unwrap_or_default(),
    };
    Ok(Graph {
        opset,
        nodes,
        inputs: graph
            .input
            .iter()
            .filter(|v| !initializers.contains_key(&v.name))
            .map(value)
            .collect(),
        outputs: graph.output.iter().map(value).collect(),
        initializers,
    })
}

/// At most this many values in one tensor (2^31: far beyond any image network's layer).
const MAX_VALUES: usize = 1 << 31;

fn constant(t: &TensorProto) -> std::result::Result<Constant, String> {
    let name = &t.name;
    if t.data_location != 0 {
        return Err(format!(
            "tensor {name:?} keeps its data in an external file, which is not supported"
        ));
    }
    let dims = t
        .dims
        .iter()
        .map(|&d| {
            usize::try_from(d).map_err(|_| format!("tensor {name:?} has a negative dimension {d}"))
        })
        .collect::<std::result::Result<Vec<_>, _>>()?;
    let count = dims
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .filter(|&c| c <= MAX_VALUES)
        .ok_or_else(|| format!("tensor {name:?} of dimensions {dims:?} is too large"))?;
    let raw = |size: usize| -> std::result::Result<Option<&[u8]>, String> {
        if t.raw_data.is_empty() {
            return Ok(None);
        }
        if t.raw_data.len() != count * size {
            return Err(format!(
                "tensor {name:?} of dimensions {dims:?} holds {} bytes, not {}",
                t.raw_data.len(),
                count * size
            ));
        }
        Ok(Some(&t.raw_data))
    };
    let data = match t.data_type {
        FLOAT => Data::Float(match raw(4)? {
            Some(b) => b
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
            None => t.float_data.clone(),
        }),
        INT64 => Data::Int(match raw(8)? {
            Some(b) => b
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                .collect(),
            None => t.int64_data.clone(),
        }),
        INT32 => Data::Int(match raw(4)? {
            Some(b) => b
                .chunks_exact(4)
                .map(|c| i64::from(i32::from_le_bytes([c[0], c[1], c[2], c[3]])))
                .collect(),
            None => t.int32_data.iter().map(|&v| i64::from(v)).collect(),
        }),
        other => {
            return Err(format!(
                "tensor {name:?} has data type {other}; only float32, int32 and int64 are supported"
            ));
        }
    };
    let len = match &data {
        Data::Float(v) => v.len(),
        Data::Int(v) => v.len(),
    };
    if len != count {
        return Err(format!(
            "tensor {name:?} of dimensions {dims:?} holds {len} values, not {count}"
        ));
    }
    Ok(Constant { dims, data })
}

/// `AttributeProto.AttributeType` codes.
fn attribute(a: &AttributeProto) -> std::result::Result<Attribute, String> {
    Ok(match a.r#type {
        1 => Attribute::Float(a.f),
        2 => Attribute::Int(a.i),
        3 => Attribute::Text(a.s.clone()),
        4 => {
            Attribute::Tensor(constant(a.t.as_ref().ok_or_else(|| {
                format!("attribute {} is a tensor without one", a.name)
            })?)?)
        }
        6 => Attribute::Floats(a.floats.clone()),
        7 => Attribute::Ints(a.ints.clone()),
        other => {
            return Err(format!(
                "attribute {} has type {other} (graphs, sparse tensors and lists of them are not supported)",
                a.name
            ));
        }
    })
}

/// Model files built for tests and the fuzzer's seeds (prost's encoding of the same
/// messages).
pub(crate) mod build {
    use super::*;

    /// A float tensor `name` of `dims`, stored raw (`raw`) or as `float_data`.
    pub(crate) fn floats(name: &str, dims: &[i64], v: &[f32], raw: bool) -> TensorProto {
        TensorProto {
            dims: dims.to_vec(),
            data_type: FLOAT,
            float_data: if raw { vec![] } else { v.to_vec() },
            raw_data: if raw {
                v.iter().flat_map(|x| x.to_le_bytes()).collect()
            } else {
                vec![]
            },
            name: name.into(),
            ..Default::default()
        }
    }

    /// An int64 tensor.
    pub(crate) fn int64s(name: &str, dims: &[i64], v: &[i64]) -> TensorProto {
        TensorProto {
            dims: dims.to_vec(),
            data_type: INT64,
            int64_data: v.to_vec(),
            name: name.into(),
            ..Default::default()
        }
    }

    /// Attribute values.
    pub(crate) enum A {
        I(i64),
        Is(Vec<i64>),
        S(&'static str),
        T(TensorProto),
    }

    /// A node of the default domain.
    /// A node, for tests that build one.
    #[cfg(test)]
    pub(crate) type NodeT = NodeProto;

    /// A node of the default domain (built).
    pub(crate) fn node(
        op: &str,
        inputs: &[&str],
        output: &str,
        attrs: Vec<(&str, A)>,
    ) -> NodeProto {
        NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![output.into()],
            name: format!("{op}_{output}"),
            op_type: op.into(),
            attribute: attrs
                .into_iter()
                .map(|(name, a)| {
                    let mut p = AttributeProto {
                        name: name.into(),
                        ..Default::default()
                    };
                    match a {
                        A::I(i) => (p.i, p.r#type) = (i, 2),
                        A::Is(v) => (p.ints, p.r#type) = (v, 7),
                        A::S(s) => (p.s, p.r#type) = (s.as_bytes().to_vec(), 3),
                        A::T(t) => (p.t, p.r#type) = (Some(t), 4),
                    }
                    p
                })
                .collect(),
            domain: String::new(),
        }
    }

    fn value(name: &str, dims: &[i64]) -> ValueInfo {
        ValueInfo {
            name: name.into(),
            r#type: Some(TypeProto {
                tensor_type: Some(TensorType {
                    elem_type: FLOAT,
                    shape: Some(TensorShape {
                        dim: dims
                            .iter()
                            .map(|&d| Dimension {
                                dim_value: Some(d),
                                dim_param: None,
                            })
                            .collect(),
                    }),
                }),
            }),
        }
    }

    /// The bytes of a model of opset 11 with one input `x` of `dims` and output `y`.
    pub(crate) fn model(
        dims: &[i64],
        nodes: Vec<NodeProto>,
        initializer: Vec<TensorProto>,
    ) -> Vec<u8> {
        ModelProto {
            ir_version: 6,
            graph: Some(GraphProto {
                node: nodes,
                initializer,
                input: vec![value("x", dims)],
                output: vec![value("y", &[])],
            }),
            opset_import: vec![OperatorSetId {
                domain: String::new(),
                version: 11,
            }],
        }
        .encode_to_vec()
    }
}

/// A small model of every operator `salient` runs (a 5 x 5 input of 3 channels: a
/// dilated convolution and its Relu, pooling, the shape arithmetic that sizes a resize,
/// the resize, a channel concat, a 1 x 1 convolution, an add and a sigmoid), with its
/// weights: the fuzzer's seed and the interpreter's test case. `weights` gives the
/// convolutions' values: 81 + 3 (first, and its bias) + 6 + 1.
#[doc(hidden)]
pub fn sample_model(weights: &[f32]) -> Vec<u8> {
    use build::*;
    let at = |from: usize, n: usize| -> Vec<f32> {
        (0..n)
            .map(|i| weights.get(from + i).copied().unwrap_or(0.5))
            .collect()
    };
    let c = |name: &str, t| node("Constant", &[], name, vec![("value", A::T(t))]);
    let nodes = vec![
        node(
            "Conv",
            &["x", "w1", "b1"],
            "c1",
            vec![
                ("dilations", A::Is(vec![2, 2])),
                ("pads", A::Is(vec![2; 4])),
                ("kernel_shape", A::Is(vec![3, 3])),
            ],
        ),
        node("Relu", &["c1"], "r1", vec![]),
        node(
            "MaxPool",
            &["r1"],
            "p",
            vec![
                ("ceil_mode", A::I(1)),
                ("kernel_shape", A::Is(vec![2, 2])),
                ("strides", A::Is(vec![2, 2])),
                ("pads", A::Is(vec![0; 4])),
            ],
        ),
        node("Shape", &["r1"], "sh", vec![]),
        c("i2", int64s("", &[], &[2])),
        c("i3", int64s("", &[], &[3])),
        node("Gather", &["sh", "i2"], "gh", vec![("axis", A::I(0))]),
        node("Gather", &["sh", "i3"], "gw", vec![("axis", A::I(0))]),
        node("Unsqueeze", &["gh"], "uh", vec![("axes", A::Is(vec![0]))]),
        node("Unsqueeze", &["gw"], "uw", vec![("axes", A::Is(vec![0]))]),
        node("Concat", &["uh", "uw"], "hw", vec![("axis", A::I(0))]),
        node("Cast", &["hw"], "hw64", vec![("to", A::I(7))]),
        node("Shape", &["p"], "ps", vec![]),
        c("s0", int64s("", &[1], &[0])),
        c("s2", int64s("", &[1], &[2])),
        node("Slice", &["ps", "s0", "s2", "s0"], "nc", vec![]),
        node("Concat", &["nc", "hw64"], "sizes", vec![("axis", A::I(0))]),
        c("roi", floats("", &[0], &[], false)),
        c("scales", floats("", &[0], &[], false)),
        node(
            "Resize",
            &["p", "roi", "scales", "sizes"],
            "u",
            vec![
                ("mode", A::S("linear")),
                ("coordinate_transformation_mode", A::S("pytorch_half_pixel")),
            ],
        ),
        node("Concat", &["u", "r1"], "cat", vec![("axis", A::I(1))]),
        node(
            "Conv",
            &["cat", "w2", "b2"],
            "c2",
            vec![("kernel_shape", A::Is(vec![1, 1]))],
        ),
        node("Add", &["c2", "c2"], "a", vec![]),
        node("Sigmoid", &["a"], "y", vec![]),
    ];
    model(
        &[1, 3, 5, 5],
        nodes,
        vec![
            floats("w1", &[3, 3, 3, 3], &at(0, 81), true),
            floats("b1", &[3], &at(81, 3), false),
            floats("w2", &[1, 6, 1, 1], &at(84, 6), true),
            floats("b2", &[1], &at(90, 1), true),
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::build::*;
    use super::*;

    #[test]
    fn a_model_reads_back_with_its_tensors_and_attributes() {
        let w = [0.5f32, -1.25, 3.0, 7.5];
        let bytes = model(
            &[1, 3, 8, 8],
            vec![node(
                "Conv",
                &["x", "w", "b"],
                "y",
                vec![
                    ("dilations", A::Is(vec![2, 2])),
                    ("group", A::I(1)),
                    ("auto_pad", A::S("NOTSET")),
                ],
            )],
            vec![
                floats("w", &[1, 1, 2, 2], &w, true),
                floats("b", &[1], &[0.25], false),
                int64s("k", &[2], &[3, -4]),
            ],
        );
        let g = parse(&bytes).unwrap();
        assert_eq!(g.opset, 11);
        assert_eq!(
            g.inputs,
            [Value {
                name: "x".into(),
                dims: vec![Some(1), Some(3), Some(8), Some(8)]
            }]
        );
        assert_eq!(
            g.initializers["w"],
            Constant {
                dims: vec![1, 1, 2, 2],
                data: Data::Float(w.to_vec())
            }
        );
        assert_eq!(g.initializers["b"].data, Data::Float(vec![0.25]));
        assert_eq!(g.initializers["k"].data, Data::Int(vec![3, -4]));
        let n = &g.nodes[0];
        assert_eq!(
            (n.op.as_str(), n.inputs.len(), n.outputs[0].as_str()),
            ("Conv", 3, "y")
        );
        assert_eq!(n.attributes["dilations"], Attribute::Ints(vec![2, 2]));
        assert_eq!(n.attributes["group"], Attribute::Int(1));
        assert_eq!(
            n.attributes["auto_pad"],
            Attribute::Text(b"NOTSET".to_vec())
        );
    }

    #[test]
    fn broken_files_are_refused_saying_what_is_wrong() {
        let err = |bytes: &[u8]| parse(bytes).err().unwrap_or_default();
        assert!(err(b"\xff\xff\xff\xff garbage").contains("not an ONNX model"));
        assert!(err(&[]).contains("without a graph"));
        let mut short = floats("w", &[2, 2], &[1.0; 4], true);
        short.raw_data.pop();
        let e = err(&model(&[1], vec![], vec![short]));
        assert!(e.contains("\"w\"") && e.contains("15 bytes, not 16"), "{e}");
        let e = err(&model(
            &[1],
            vec![],
            vec![floats("w", &[3], &[1.0; 2], false)],
        ));
        assert!(e.contains("holds 2 values, not 3"), "{e}");
        let mut external = floats("w", &[1], &[1.0], false);
        external.data_location = 1;
        assert!(err(&model(&[1], vec![], vec![external])).contains("external file"));
        let mut doubles = floats("d", &[1], &[1.0], false);
        doubles.data_type = 11;
        assert!(err(&model(&[1], vec![], vec![doubles])).contains("data type 11"));
        let e = err(&model(
            &[1],
            vec![],
            vec![floats("huge", &[1 << 20, 1 << 20], &[], false)],
        ));
        assert!(e.contains("too large"), "{e}");
    }
}
