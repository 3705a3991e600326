//! ONNX graphs of hcswarm's networks, written through tract-onnx's protobuf types, and the
//! reference forward passes they must match.
//!
//! - [`Mlp`] and [`actor_onnx`]: the actor, `obs [batch, obs_dim]` (and `consensus
//!   [batch, C]`) to `action [batch, 2]` squashed by tanh into [-1, 1].
//! - [`ConsensusNet`] and [`consensus_onnx`]: the hierarchical consensus,
//!   `obs_history [batch, H, obs_dim]` (row 0 newest) to `consensus [batch, C]` and
//!   `classes [batch, layers]` (int64). Layer m (1-based) reads rows `0, s, ..., (m-1) s`;
//!   its student MLP gives K logits whose argmax is the layer's class; each class becomes a
//!   token (class embedding plus layer embedding); multi-head self-attention over the
//!   tokens, an output projection and a mean over tokens give the consensus vector.

use crate::manifest::ConsensusSpec;
use prost::Message;
use tract_onnx::pb::{
    AttributeProto, GraphProto, ModelProto, NodeProto, OperatorSetIdProto, TensorProto,
    TensorShapeProto, TypeProto, ValueInfoProto, attribute_proto::AttributeType,
    tensor_proto::DataType, tensor_shape_proto, type_proto,
};

/// ONNX opset of every exported model.
pub const OPSET: i64 = 17;
/// ONNX IR version of every exported model.
pub const IR_VERSION: i64 = 8;

/// Element-wise activation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    Relu,
    Tanh,
}

impl Activation {
    fn apply(self, x: f32) -> f32 {
        match self {
            Activation::Relu => x.max(0.0),
            Activation::Tanh => x.tanh(),
        }
    }

    fn op(self) -> &'static str {
        match self {
            Activation::Relu => "Relu",
            Activation::Tanh => "Tanh",
        }
    }
}

/// A fully connected layer: `y = x W + b`, `W` stored row-major as `[inputs, outputs]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Dense {
    pub inputs: usize,
    pub outputs: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

impl Dense {
    fn forward(&self, x: &[f32]) -> Vec<f32> {
        let mut y = self.bias.clone();
        for (i, xi) in x.iter().enumerate() {
            let row = &self.weight[i * self.outputs..(i + 1) * self.outputs];
            for (yj, w) in y.iter_mut().zip(row) {
                *yj += xi * w;
            }
        }
        y
    }
}

/// A multi-layer perceptron: hidden activation after every layer but the last, optional
/// output activation after the last.
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp {
    pub layers: Vec<Dense>,
    pub hidden_activation: Activation,
    pub output_activation: Option<Activation>,
}

impl Mlp {
    /// Reference forward pass of one sample.
    pub fn forward(&self, x: &[f32]) -> Vec<f32> {
        let mut h = x.to_vec();
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            h = layer.forward(&h);
            let act = if i < last {
                Some(self.hidden_activation)
            } else {
                self.output_activation
            };
            if let Some(a) = act {
                h.iter_mut().for_each(|v| *v = a.apply(*v));
            }
        }
        h
    }

    /// An MLP of the given layer sizes with seeded uniform (Glorot) weights: for tests,
    /// fixtures and benchmarks.
    pub fn seeded(
        sizes: &[usize],
        hidden: Activation,
        output: Option<Activation>,
        seed: u64,
    ) -> Self {
        let mut rng = SplitMix(seed);
        let layers = sizes
            .windows(2)
            .map(|w| {
                let limit = (6.0 / (w[0] + w[1]) as f32).sqrt();
                Dense {
                    inputs: w[0],
                    outputs: w[1],
                    weight: (0..w[0] * w[1]).map(|_| rng.uniform(limit)).collect(),
                    bias: (0..w[1]).map(|_| rng.uniform(0.1)).collect(),
                }
            })
            .collect();
        Self {
            layers,
            hidden_activation: hidden,
            output_activation: output,
        }
    }

    pub fn input_size(&self) -> usize {
        self.layers[0].inputs
    }

    pub fn output_size(&self) -> usize {
        self.layers.last().map_or(0, |l| l.outputs)
    }
}

/// The hierarchical consensus network (see the module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct ConsensusNet {
    pub obs_dim: usize,
    pub spec: ConsensusSpec,
    /// Attention heads; must divide `spec.size`.
    pub heads: usize,
    /// Student of layer m (index m - 1): `m * obs_dim` inputs, `spec.classes` logits.
    pub students: Vec<Mlp>,
    /// The attention over the layers' class tokens.
    pub attention: AttentionWeights,
}

/// The weights of the consensus's attention, row-major: embeddings of the classes and of
/// the layers, and the four projections of one multi-head attention.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct AttentionWeights {
    /// `[classes, size]`.
    pub class_embedding: Vec<f32>,
    /// `[layers, size]`.
    pub layer_embedding: Vec<f32>,
    /// Query, key, value and output projections, each `[size, size]`.
    pub w_query: Vec<f32>,
    pub w_key: Vec<f32>,
    pub w_value: Vec<f32>,
    pub w_out: Vec<f32>,
}

impl AttentionWeights {
    /// From the six tensors in the order a checkpoint stores them: class and layer
    /// embeddings, then the query, key, value and output projections.
    pub fn from_tensors(
        [
            class_embedding,
            layer_embedding,
            w_query,
            w_key,
            w_value,
            w_out,
        ]: [Vec<f32>; 6],
    ) -> Self {
        Self {
            class_embedding,
            layer_embedding,
            w_query,
            w_key,
            w_value,
            w_out,
        }
    }

    /// The six tensors in [`AttentionWeights::from_tensors`] order.
    pub fn into_tensors(self) -> [Vec<f32>; 6] {
        [
            self.class_embedding,
            self.layer_embedding,
            self.w_query,
            self.w_key,
            self.w_value,
            self.w_out,
        ]
    }
}

fn matvec(x: &[f32], w: &[f32], n: usize) -> Vec<f32> {
    let mut y = vec![0.0; n];
    for (i, xi) in x.iter().enumerate() {
        for (yj, wij) in y.iter_mut().zip(&w[i * n..(i + 1) * n]) {
            *yj += xi * wij;
        }
    }
    y
}

impl ConsensusNet {
    /// Rows of history the network reads (`(layers - 1) * stride + 1`).
    pub fn history(&self) -> usize {
        (self.spec.layers - 1) * self.spec.stride + 1
    }

    /// Reference forward pass of one sample: `history` is `[H, obs_dim]`, row 0 newest.
    /// Returns the consensus vector and each layer's class.
    pub fn forward(&self, history: &[f32]) -> (Vec<f32>, Vec<i64>) {
        let (e, m_layers, d) = (self.spec.size, self.spec.layers, self.obs_dim);
        let mut tokens = Vec::with_capacity(m_layers);
        let mut classes = Vec::with_capacity(m_layers);
        for m in 1..=m_layers {
            let input: Vec<f32> = (0..m)
                .flat_map(|r| {
                    let row = r * self.spec.stride;
                    history[row * d..(row + 1) * d].iter().copied()
                })
                .collect();
            let logits = self.students[m - 1].forward(&input);
            // First maximum, as ONNX ArgMax picks.
            let class = logits
                .iter()
                .enumerate()
                .fold((0, f32::NEG_INFINITY), |best, (k, &v)| {
                    if v > best.1 { (k, v) } else { best }
                })
                .0;
            classes.push(class as i64);
            let token: Vec<f32> = (0..e)
                .map(|j| {
                    self.attention.class_embedding[class * e + j]
                        + self.attention.layer_embedding[(m - 1) * e + j]
                })
                .collect();
            tokens.push(token);
        }
        let q: Vec<Vec<f32>> = tokens
            .iter()
            .map(|t| matvec(t, &self.attention.w_query, e))
            .collect();
        let k: Vec<Vec<f32>> = tokens
            .iter()
            .map(|t| matvec(t, &self.attention.w_key, e))
            .collect();
        let v: Vec<Vec<f32>> = tokens
            .iter()
            .map(|t| matvec(t, &self.attention.w_value, e))
            .collect();
        let hd = e / self.heads;
        let scale = 1.0 / (hd as f32).sqrt();
        let mut attended = vec![vec![0.0f32; e]; m_layers];
        for h in 0..self.heads {
            let span = h * hd..(h + 1) * hd;
            for i in 0..m_layers {
                let scores: Vec<f32> = (0..m_layers)
                    .map(|j| {
                        q[i][span.clone()]
                            .iter()
                            .zip(&k[j][span.clone()])
                            .map(|(a, b)| a * b)
                            .sum::<f32>()
                            * scale
                    })
                    .collect();
                let max = scores.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let exp: Vec<f32> = scores.iter().map(|s| (s - max).exp()).collect();
                let total: f32 = exp.iter().sum();
                for (j, w) in exp.iter().enumerate() {
                    for c in span.clone() {
                        attended[i][c] += w / total * v[j][c];
                    }
                }
            }
        }
        let mut consensus = vec![0.0; e];
        for a in &attended {
            for (c, o) in consensus
                .iter_mut()
                .zip(matvec(a, &self.attention.w_out, e))
            {
                *c += o / m_layers as f32;
            }
        }
        (consensus, classes)
    }

    /// A network with seeded weights: for tests, fixtures and benchmarks.
    pub fn seeded(
        obs_dim: usize,
        spec: ConsensusSpec,
        heads: usize,
        hidden: usize,
        seed: u64,
    ) -> Self {
        let mut rng = SplitMix(seed ^ 0xC0FFEE);
        let e = spec.size;
        let students = (1..=spec.layers)
            .map(|m| {
                Mlp::seeded(
                    &[m * obs_dim, hidden, spec.classes],
                    Activation::Relu,
                    None,
                    seed + m as u64,
                )
            })
            .collect();
        let mut init =
            |n: usize, limit: f32| (0..n).map(|_| rng.uniform(limit)).collect::<Vec<f32>>();
        let proj = (3.0 / e as f32).sqrt();
        Self {
            obs_dim,
            heads,
            students,
            attention: AttentionWeights {
                class_embedding: init(spec.classes * e, 1.0),
                layer_embedding: init(spec.layers * e, 1.0),
                w_query: init(e * e, proj),
                w_key: init(e * e, proj),
                w_value: init(e * e, proj),
                w_out: init(e * e, proj),
            },
            spec,
        }
    }
}

/// Deterministic generator for seeded weights (SplitMix64).
struct SplitMix(u64);

impl SplitMix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn uniform(&mut self, limit: f32) -> f32 {
        let unit = (self.next() >> 40) as f32 / (1u64 << 24) as f32;
        (2.0 * unit - 1.0) * limit
    }
}

/// A tensor dimension of a graph input or output.
#[derive(Clone, Copy)]
enum Dim {
    Batch,
    Fixed(usize),
}

/// Accumulates nodes and initializers of one graph.
#[derive(Default)]
struct GraphBuilder {
    nodes: Vec<NodeProto>,
    initializers: Vec<TensorProto>,
    counter: usize,
}

fn attr_int(name: &str, value: i64) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        r#type: AttributeType::Int as i32,
        i: value,
        ..Default::default()
    }
}

fn attr_ints(name: &str, values: &[i64]) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        r#type: AttributeType::Ints as i32,
        ints: values.to_vec(),
        ..Default::default()
    }
}

fn value_info(name: &str, elem: DataType, dims: &[Dim]) -> ValueInfoProto {
    let dim = dims
        .iter()
        .map(|d| tensor_shape_proto::Dimension {
            value: Some(match d {
                Dim::Batch => tensor_shape_proto::dimension::Value::DimParam("batch".into()),
                Dim::Fixed(n) => tensor_shape_proto::dimension::Value::DimValue(*n as i64),
            }),
            ..Default::default()
        })
        .collect();
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            value: Some(type_proto::Value::TensorType(type_proto::Tensor {
                elem_type: elem as i32,
                shape: Some(TensorShapeProto { dim }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

impl GraphBuilder {
    fn fresh(&mut self, prefix: &str) -> String {
        self.counter += 1;
        format!("{prefix}_{}", self.counter)
    }

    fn f32_const(&mut self, prefix: &str, dims: &[usize], data: &[f32]) -> String {
        debug_assert_eq!(dims.iter().product::<usize>(), data.len());
        let name = self.fresh(prefix);
        self.initializers.push(TensorProto {
            name: name.clone(),
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: DataType::Float as i32,
            raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ..Default::default()
        });
        name
    }

    fn i64_const(&mut self, prefix: &str, dims: &[usize], data: &[i64]) -> String {
        let name = self.fresh(prefix);
        self.initializers.push(TensorProto {
            name: name.clone(),
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: DataType::Int64 as i32,
            raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ..Default::default()
        });
        name
    }

    /// Adds a node with one output, named `output` or a fresh name.
    fn node(
        &mut self,
        op: &str,
        inputs: &[&str],
        attributes: Vec<AttributeProto>,
        output: Option<&str>,
    ) -> String {
        let out = output.map_or_else(|| self.fresh(&op.to_lowercase()), str::to_owned);
        let name = self.fresh(op);
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![out.clone()],
            name,
            op_type: op.into(),
            attribute: attributes,
            ..Default::default()
        });
        out
    }

    /// An MLP applied to `input`; the last node's output is named `output` when given.
    fn mlp(&mut self, mlp: &Mlp, input: &str, prefix: &str, output: Option<&str>) -> String {
        let mut h = input.to_owned();
        let last = mlp.layers.len() - 1;
        for (i, layer) in mlp.layers.iter().enumerate() {
            let w = self.f32_const(
                &format!("{prefix}_w{i}"),
                &[layer.inputs, layer.outputs],
                &layer.weight,
            );
            let b = self.f32_const(&format!("{prefix}_b{i}"), &[layer.outputs], &layer.bias);
            let act = if i < last {
                Some(mlp.hidden_activation)
            } else {
                mlp.output_activation
            };
            let gemm_out = if i == last && act.is_none() {
                output
            } else {
                None
            };
            h = self.node("Gemm", &[&h, &w, &b], vec![], gemm_out);
            if let Some(a) = act {
                let act_out = if i == last { output } else { None };
                h = self.node(a.op(), &[&h], vec![], act_out);
            }
        }
        h
    }

    fn finish(
        self,
        name: &str,
        inputs: Vec<ValueInfoProto>,
        outputs: Vec<ValueInfoProto>,
    ) -> Vec<u8> {
        let model = ModelProto {
            ir_version: IR_VERSION,
            opset_import: vec![OperatorSetIdProto {
                domain: String::new(),
                version: OPSET,
            }],
            producer_name: "hcswarm".into(),
            producer_version: env!("CARGO_PKG_VERSION").into(),
            graph: Some(GraphProto {
                name: name.into(),
                node: self.nodes,
                initializer: self.initializers,
                input: inputs,
                output: outputs,
                ..Default::default()
            }),
            ..Default::default()
        };
        model.encode_to_vec()
    }
}

/// The actor as ONNX: input `obs [batch, obs_dim]` (plus `consensus [batch, C]` when
/// `consensus_size` is given, concatenated after the observation), output
/// `action [batch, mlp outputs]`. The MLP's input size must be `obs_dim + C`.
pub fn actor_onnx(obs_dim: usize, consensus_size: Option<usize>, mlp: &Mlp) -> Vec<u8> {
    assert_eq!(
        mlp.input_size(),
        obs_dim + consensus_size.unwrap_or(0),
        "actor input size"
    );
    let mut g = GraphBuilder::default();
    let mut inputs = vec![value_info(
        "obs",
        DataType::Float,
        &[Dim::Batch, Dim::Fixed(obs_dim)],
    )];
    let x = match consensus_size {
        Some(c) => {
            inputs.push(value_info(
                "consensus",
                DataType::Float,
                &[Dim::Batch, Dim::Fixed(c)],
            ));
            g.node(
                "Concat",
                &["obs", "consensus"],
                vec![attr_int("axis", 1)],
                None,
            )
        }
        None => "obs".to_owned(),
    };
    g.mlp(mlp, &x, "actor", Some("action"));
    let outputs = vec![value_info(
        "action",
        DataType::Float,
        &[Dim::Batch, Dim::Fixed(mlp.output_size())],
    )];
    g.finish("hcswarm_actor", inputs, outputs)
}

/// The consensus network as ONNX (see the module docs for its structure).
pub fn consensus_onnx(net: &ConsensusNet) -> Vec<u8> {
    let (e, layers, heads) = (net.spec.size, net.spec.layers, net.heads);
    assert!(
        heads > 0 && e % heads == 0,
        "heads must divide the consensus size"
    );
    let hd = e / heads;
    let d = net.obs_dim;
    let mut g = GraphBuilder::default();
    let class_emb = g.f32_const(
        "class_embedding",
        &[net.spec.classes, e],
        &net.attention.class_embedding,
    );
    let mut tokens = Vec::new();
    let mut classes = Vec::new();
    for m in 1..=layers {
        let rows: Vec<i64> = (0..m).map(|r| (r * net.spec.stride) as i64).collect();
        let idx = g.i64_const("rows", &[m], &rows);
        let picked = g.node(
            "Gather",
            &["obs_history", &idx],
            vec![attr_int("axis", 1)],
            None,
        );
        let shape = g.i64_const("flat", &[2], &[-1, (m * d) as i64]);
        let flat = g.node("Reshape", &[&picked, &shape], vec![], None);
        let logits = g.mlp(&net.students[m - 1], &flat, &format!("student{m}"), None);
        let class = g.node(
            "ArgMax",
            &[&logits],
            vec![attr_int("axis", 1), attr_int("keepdims", 1)],
            None,
        );
        let emb = g.node(
            "Gather",
            &[&class_emb, &class],
            vec![attr_int("axis", 0)],
            None,
        );
        let layer_emb = g.f32_const(
            "layer_embedding",
            &[1, e],
            &net.attention.layer_embedding[(m - 1) * e..m * e],
        );
        tokens.push(g.node("Add", &[&emb, &layer_emb], vec![], None));
        classes.push(class);
    }
    let token_refs: Vec<&str> = tokens.iter().map(String::as_str).collect();
    let t = g.node("Concat", &token_refs, vec![attr_int("axis", 1)], None);
    let class_refs: Vec<&str> = classes.iter().map(String::as_str).collect();
    g.node(
        "Concat",
        &class_refs,
        vec![attr_int("axis", 1)],
        Some("classes"),
    );

    let heads_shape = g.i64_const(
        "heads_shape",
        &[4],
        &[0, layers as i64, heads as i64, hd as i64],
    );
    let project = |g: &mut GraphBuilder, w: &[f32], perm: &[i64]| {
        let w = g.f32_const("proj", &[e, e], w);
        let p = g.node("MatMul", &[&t, &w], vec![], None);
        let split = g.node("Reshape", &[&p, &heads_shape], vec![], None);
        g.node("Transpose", &[&split], vec![attr_ints("perm", perm)], None)
    };
    let q = project(&mut g, &net.attention.w_query, &[0, 2, 1, 3]);
    let k = project(&mut g, &net.attention.w_key, &[0, 2, 3, 1]);
    let v = project(&mut g, &net.attention.w_value, &[0, 2, 1, 3]);
    let scores = g.node("MatMul", &[&q, &k], vec![], None);
    let scale = g.f32_const("scale", &[], &[1.0 / (hd as f32).sqrt()]);
    let scaled = g.node("Mul", &[&scores, &scale], vec![], None);
    let weights = g.node("Softmax", &[&scaled], vec![attr_int("axis", -1)], None);
    let mixed = g.node("MatMul", &[&weights, &v], vec![], None);
    let merged = g.node(
        "Transpose",
        &[&mixed],
        vec![attr_ints("perm", &[0, 2, 1, 3])],
        None,
    );
    let token_shape = g.i64_const("token_shape", &[3], &[0, layers as i64, e as i64]);
    let joined = g.node("Reshape", &[&merged, &token_shape], vec![], None);
    let w_out = g.f32_const("w_out", &[e, e], &net.attention.w_out);
    let out = g.node("MatMul", &[&joined, &w_out], vec![], None);
    g.node(
        "ReduceMean",
        &[&out],
        vec![attr_ints("axes", &[1]), attr_int("keepdims", 0)],
        Some("consensus"),
    );
    let inputs = vec![value_info(
        "obs_history",
        DataType::Float,
        &[Dim::Batch, Dim::Fixed(net.history()), Dim::Fixed(d)],
    )];
    let outputs = vec![
        value_info("consensus", DataType::Float, &[Dim::Batch, Dim::Fixed(e)]),
        value_info(
            "classes",
            DataType::Int64,
            &[Dim::Batch, Dim::Fixed(layers)],
        ),
    ];
    g.finish("hcswarm_consensus", inputs, outputs)
}
