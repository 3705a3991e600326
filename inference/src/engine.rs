//! A loaded bundle: tract plans for the consensus and actor models, checked against the
//! bundle contract, with batched inference.

use hcswarm_bundle::{BundleFiles, Manifest};
use prost::Message;
use std::sync::{Arc, Mutex};
use tract_onnx::pb::{ModelProto, tensor_shape_proto::dimension::Value as DimValue, type_proto};
use tract_onnx::prelude::*;

/// Why a bundle cannot serve.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    #[error("{file} is not a valid ONNX model: {message}")]
    Onnx { file: String, message: String },
    #[error("{file} does not follow the bundle contract: {message}")]
    Interface { file: String, message: String },
    #[error("trial inference failed: {0}")]
    Trial(String),
    #[error("inference failed: {0}")]
    Inference(String),
}

type Plan = Arc<TypedRunnableModel>;

/// Most observations answered by one batched inference; the trial runs every plan up to it.
pub const MAX_BATCH: usize = 256;

/// Inputs of one batched inference.
pub struct BatchInput<'a> {
    /// `[batch, obs_dim]`: each robot's newest observation.
    pub obs: &'a [f32],
    /// `[batch, H, obs_dim]`: each robot's history, row 0 newest (ignored without consensus).
    pub history: &'a [f32],
    pub batch: usize,
}

/// Outputs of one batched inference.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BatchOutput {
    /// One action per robot.
    pub actions: Vec<[f32; 2]>,
    /// `[batch, layers]` consensus classes (empty without consensus).
    pub classes: Vec<Vec<u32>>,
}

/// A bundle ready to serve.
pub struct Engine {
    manifest: Manifest,
    /// Execution states of the consensus and actor plans, reused across calls so a call
    /// allocates no plan state (the lock is uncontended: one inference thread).
    states: Mutex<States>,
}

struct States {
    consensus: Option<TypedSimpleState>,
    actors: Vec<TypedSimpleState>,
    /// The same models with the batch fixed to 1: a lone robot's call skips shape work.
    consensus_one: Option<TypedSimpleState>,
    actors_one: Vec<TypedSimpleState>,
}

/// Shape of a graph input or output as the ONNX file declares it: `None` for a symbolic dim.
pub(crate) type DeclaredShape = Vec<Option<i64>>;

pub(crate) fn declared(model: &ModelProto, outputs: bool) -> Vec<(String, i32, DeclaredShape)> {
    let Some(graph) = &model.graph else {
        return vec![];
    };
    let initializers: std::collections::HashSet<&str> =
        graph.initializer.iter().map(|t| t.name.as_str()).collect();
    let list = if outputs { &graph.output } else { &graph.input };
    list.iter()
        .filter(|v| !initializers.contains(v.name.as_str()))
        .map(|v| {
            let (elem, shape) = match v.r#type.as_ref().and_then(|t| t.value.as_ref()) {
                Some(type_proto::Value::TensorType(t)) => (
                    t.elem_type,
                    t.shape
                        .as_ref()
                        .map(|s| {
                            s.dim
                                .iter()
                                .map(|d| match d.value {
                                    Some(DimValue::DimValue(n)) => Some(n),
                                    _ => None,
                                })
                                .collect()
                        })
                        .unwrap_or_default(),
                ),
                None => (0, vec![]),
            };
            (v.name.clone(), elem, shape)
        })
        .collect()
}

const FLOAT: i32 = 1;
const INT64: i32 = 7;

fn check_io(
    file: &str,
    found: &[(String, i32, DeclaredShape)],
    expected: &[(&str, i32, &[Option<i64>])],
    what: &str,
) -> Result<(), EngineError> {
    let err = |message: String| EngineError::Interface {
        file: file.to_owned(),
        message,
    };
    let names: Vec<&str> = found.iter().map(|f| f.0.as_str()).collect();
    let wanted: Vec<&str> = expected.iter().map(|e| e.0).collect();
    if names != wanted {
        return Err(err(format!(
            "{what} are {names:?}, the contract needs {wanted:?}"
        )));
    }
    for ((name, elem, shape), (_, want_elem, want_shape)) in found.iter().zip(expected) {
        if elem != want_elem {
            return Err(err(format!(
                "{what} {name} has element type {elem}, the contract needs {want_elem}"
            )));
        }
        let fits = shape.len() == want_shape.len()
            && shape
                .iter()
                .zip(want_shape.iter())
                .all(|(got, want)| want.is_none() || got == want);
        if !fits {
            let show = |s: &[Option<i64>]| {
                s.iter()
                    .map(|d| d.map_or("batch".to_owned(), |n| n.to_string()))
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            return Err(err(format!(
                "{what} {name} has shape [{}], the contract needs [{}]",
                show(shape),
                show(want_shape)
            )));
        }
    }
    Ok(())
}

/// Loads and optimises a model; with `batch_one_inputs`, the inputs are fixed to these
/// shapes (batch 1), which lets tract drop the symbolic-shape work of each call.
/// Parses and optimises a model with tract. tract panics on some malformed graphs (the
/// fuzzer found one: an output named by no node), so a panic is caught and refuses the
/// model like any other parse error; the caller's active bundle keeps serving.
fn load_plan(
    file: &str,
    bytes: &[u8],
    batch_one_inputs: Option<&[Vec<usize>]>,
) -> Result<Plan, EngineError> {
    std::panic::catch_unwind(|| load_plan_unguarded(file, bytes, batch_one_inputs)).unwrap_or_else(
        |panic| {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "a panic".into());
            Err(EngineError::Onnx {
                file: file.to_owned(),
                message: format!("tract could not load it ({what})"),
            })
        },
    )
}

fn load_plan_unguarded(
    file: &str,
    bytes: &[u8],
    batch_one_inputs: Option<&[Vec<usize>]>,
) -> Result<Plan, EngineError> {
    let onnx_err = |e: anyhow::Error| EngineError::Onnx {
        file: file.to_owned(),
        message: format!("{e:#}"),
    };
    let mut model = tract_onnx::onnx()
        .model_for_read(&mut &bytes[..])
        .map_err(onnx_err)?;
    if let Some(shapes) = batch_one_inputs {
        for (i, shape) in shapes.iter().enumerate() {
            model = model
                .with_input_fact(i, InferenceFact::dt_shape(f32::datum_type(), shape))
                .map_err(onnx_err)?;
        }
    }
    model
        .into_optimized()
        .map_err(onnx_err)?
        .into_runnable()
        .map_err(onnx_err)
}

fn parse_proto(file: &str, bytes: &[u8]) -> Result<ModelProto, EngineError> {
    let proto = ModelProto::decode(bytes).map_err(|e| EngineError::Onnx {
        file: file.to_owned(),
        message: e.to_string(),
    })?;
    // Every graph output must name a value the graph defines (tract's parser indexes by
    // the name and panics otherwise; the fuzzer found it).
    if let Some(g) = &proto.graph {
        let defined: std::collections::HashSet<&str> = g
            .input
            .iter()
            .map(|v| v.name.as_str())
            .chain(g.initializer.iter().map(|t| t.name.as_str()))
            .chain(
                g.node
                    .iter()
                    .flat_map(|n| n.output.iter().map(String::as_str)),
            )
            .collect();
        if let Some(o) = g.output.iter().find(|o| !defined.contains(o.name.as_str())) {
            return Err(EngineError::Interface {
                file: file.to_owned(),
                message: format!("output {:?} is defined by no node, input or weight", o.name),
            });
        }
    }
    // Saturating ops (tract's tanh among them) can hide non-finite weights from a trial
    // inference, so look at the weights themselves.
    for t in proto.graph.iter().flat_map(|g| &g.initializer) {
        if t.data_type != FLOAT {
            continue;
        }
        let raw = t
            .raw_data
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]));
        if raw
            .chain(t.float_data.iter().copied())
            .any(|v| !v.is_finite())
        {
            return Err(EngineError::Interface {
                file: file.to_owned(),
                message: format!("weights {} are not all finite", t.name),
            });
        }
    }
    Ok(proto)
}

impl Engine {
    /// Loads a verified bundle: parses each model, checks its inputs and outputs against
    /// the contract, optimises it with a symbolic batch, and runs a trial inference on
    /// zeros, on the manifest's sample observation and on `recorded` when given.
    pub fn load(bundle: &BundleFiles, recorded: Option<&[f32]>) -> Result<Self, EngineError> {
        let m = &bundle.manifest;
        let obs = m.observation.size as i64;
        let mut consensus = None;
        let mut consensus_one = None;
        if let Some(spec) = &m.consensus {
            let file = "consensus.onnx";
            let bytes = bundle.file(file).ok_or_else(|| EngineError::Onnx {
                file: file.into(),
                message: "missing".into(),
            })?;
            let proto = parse_proto(file, bytes)?;
            let h = m.history as i64;
            check_io(
                file,
                &declared(&proto, false),
                &[("obs_history", FLOAT, &[None, Some(h), Some(obs)])],
                "inputs",
            )?;
            check_io(
                file,
                &declared(&proto, true),
                &[
                    ("consensus", FLOAT, &[None, Some(spec.size as i64)]),
                    ("classes", INT64, &[None, Some(spec.layers as i64)]),
                ],
                "outputs",
            )?;
            consensus = Some(load_plan(file, bytes, None)?);
            consensus_one = Some(load_plan(
                file,
                bytes,
                Some(&[vec![1, m.history, m.observation.size]]),
            )?);
        }
        let mut actors = Vec::new();
        let mut actors_one = Vec::new();
        for file in m.actor_files() {
            let bytes = bundle.file(&file).ok_or_else(|| EngineError::Onnx {
                file: file.clone(),
                message: "missing".into(),
            })?;
            let proto = parse_proto(&file, bytes)?;
            let obs_shape = [None, Some(obs)];
            let c_shape = m.consensus.as_ref().map(|c| [None, Some(c.size as i64)]);
            let mut inputs: Vec<(&str, i32, &[Option<i64>])> = vec![("obs", FLOAT, &obs_shape)];
            if let Some(c) = &c_shape {
                inputs.push(("consensus", FLOAT, c));
            }
            check_io(&file, &declared(&proto, false), &inputs, "inputs")?;
            check_io(
                &file,
                &declared(&proto, true),
                &[("action", FLOAT, &[None, Some(2)])],
                "outputs",
            )?;
            actors.push(load_plan(&file, bytes, None)?);
            let mut one = vec![vec![1, m.observation.size]];
            if let Some(c) = &m.consensus {
                one.push(vec![1, c.size]);
            }
            actors_one.push(load_plan(&file, bytes, Some(&one))?);
        }
        let spawn = |plan: &Plan| {
            plan.spawn().map_err(|e| EngineError::Onnx {
                file: "model".into(),
                message: format!("{e:#}"),
            })
        };
        let states = States {
            consensus: consensus.as_ref().map(spawn).transpose()?,
            actors: actors.iter().map(spawn).collect::<Result<_, _>>()?,
            consensus_one: consensus_one.as_ref().map(spawn).transpose()?,
            actors_one: actors_one.iter().map(spawn).collect::<Result<_, _>>()?,
        };
        let engine = Self {
            manifest: m.clone(),
            states: Mutex::new(states),
        };
        engine.trial(recorded)?;
        Ok(engine)
    }

    fn trial(&self, recorded: Option<&[f32]>) -> Result<(), EngineError> {
        let d = self.manifest.observation.size;
        let h = self.manifest.history;
        let mut cases: Vec<(&str, Vec<f32>)> = vec![("zeros", vec![0.0; d])];
        if let Some(s) = &self.manifest.sample_observation {
            cases.push(("the manifest's sample observation", s.clone()));
        }
        if let Some(r) = recorded.filter(|r| r.len() == d) {
            cases.push(("a recorded observation", r.to_vec()));
        }
        let layers = self.manifest.consensus.as_ref().map_or(0, |c| c.layers);
        for (what, obs) in cases {
            // Every plan the worker runs: the lone robot's (batch 1) and the batched one at
            // the smallest and largest batch it forms.
            for batch in [1, 2, MAX_BATCH] {
                let obs: Vec<f32> = (0..batch).flat_map(|_| obs.iter().copied()).collect();
                let history: Vec<f32> = (0..batch * h)
                    .flat_map(|_| obs[..d].iter().copied())
                    .collect();
                for actor in 0..self.actor_count() {
                    let out = self
                        .infer(
                            actor,
                            &BatchInput {
                                obs: &obs,
                                history: &history,
                                batch,
                            },
                        )
                        .map_err(|e| {
                            EngineError::Trial(format!("on {what} at batch {batch}: {e}"))
                        })?;
                    let shaped = out.actions.len() == batch
                        && (layers == 0
                            || (out.classes.len() == batch
                                && out.classes.iter().all(|c| c.len() == layers)));
                    if !shaped {
                        return Err(EngineError::Trial(format!(
                            "on {what} at batch {batch}, actor {actor} answered {} actions and {} class rows",
                            out.actions.len(),
                            out.classes.len()
                        )));
                    }
                    if let Some(a) = out
                        .actions
                        .iter()
                        .find(|a| !a.iter().all(|v| v.is_finite() && (-1.0..=1.0).contains(v)))
                    {
                        return Err(EngineError::Trial(format!(
                            "on {what} at batch {batch}, actor {actor} gave {a:?}: actions must be finite and in [-1, 1]"
                        )));
                    }
                }
            }
        }
        Ok(())
    }

    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// Number of actor models (one per agent index for HAPPO bundles).
    pub fn actor_count(&self) -> usize {
        self.manifest.actors
    }

    /// [`Engine::infer`] one robot at a time (batch 1), so each robot's answer depends on
    /// its own observation and history alone, to the bit: a batched plan's arithmetic can
    /// differ in the last bit with the batch's size and the robot's row in it (measured on
    /// the bundled models: 1-16 of 20 actions by up to 2e-7).
    pub fn infer_each(
        &self,
        actor_index: usize,
        input: &BatchInput<'_>,
    ) -> Result<BatchOutput, EngineError> {
        let b = input.batch;
        if b <= 1 {
            return self.infer(actor_index, input);
        }
        let d = self.manifest.observation.size;
        let hd = input.history.len() / b;
        let mut out = BatchOutput::default();
        for i in 0..b {
            let one = self.infer(
                actor_index,
                &BatchInput {
                    obs: &input.obs[i * d..(i + 1) * d],
                    history: &input.history[i * hd..(i + 1) * hd],
                    batch: 1,
                },
            )?;
            out.actions.extend(one.actions);
            out.classes.extend(one.classes);
        }
        Ok(out)
    }

    /// Runs consensus (when present) then actor `actor_index` on a batch.
    pub fn infer(
        &self,
        actor_index: usize,
        input: &BatchInput<'_>,
    ) -> Result<BatchOutput, EngineError> {
        let d = self.manifest.observation.size;
        let b = input.batch;
        let fail = |e: anyhow::Error| EngineError::Inference(format!("{e:#}"));
        let obs = Tensor::from_shape(&[b, d], input.obs).map_err(fail)?;
        let mut classes = Vec::new();
        let mut actor_inputs: TVec<TValue> = tvec![obs.into()];
        // A panic inside tract (caught by the worker) leaves the lock poisoned; the states
        // are rebuilt by every run, so carry on with them.
        let mut guard = self
            .states
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let states = &mut *guard;
        let (consensus_state, actor_states) = if b == 1 {
            (states.consensus_one.as_mut(), &mut states.actors_one)
        } else {
            (states.consensus.as_mut(), &mut states.actors)
        };
        if let Some(state) = consensus_state {
            let h = self.manifest.history;
            let hist = Tensor::from_shape(&[b, h, d], input.history).map_err(fail)?;
            let out = state.run(tvec![hist.into()]).map_err(fail)?;
            let cls = out[1].to_plain_array_view::<i64>().map_err(fail)?;
            classes = cls
                .outer_iter()
                .map(|row| row.iter().map(|&c| c.max(0) as u32).collect())
                .collect();
            actor_inputs.push(out[0].clone());
        }
        let n = actor_states.len();
        let state = &mut actor_states[actor_index % n];
        let out = state.run(actor_inputs).map_err(fail)?;
        let action = out[0].to_plain_array_view::<f32>().map_err(fail)?;
        let actions = action.outer_iter().map(|row| [row[0], row[1]]).collect();
        Ok(BatchOutput { actions, classes })
    }
}
