//! [`Batched`]: the simulator's `BatchedEnv` behind numpy arrays.

use hcswarm_core::Task;
use hcswarm_sim::{BatchedEnv, Recording, TaskConfig, safety_config};
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayDescrMethods, PyArrayMethods, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// B environments of one task with N robots each, stepped together (`hcswarm.BatchedEnv`).
///
/// Arrays are float32 and row-major: observations `(B, N, obs_dim)`, actions `(B, N, 2)` in
/// [-1, 1], the global state `(B, state_dim)`. An environment whose episode ends is reset
/// within the step: the observations then hold its next episode's first, and the step's
/// `info["final_obs"]` the finished episode's last.
#[pyclass(module = "hcswarm._hcswarm", name = "BatchedEnv")]
pub struct Batched {
    config: TaskConfig,
    num_envs: usize,
    safety: bool,
    env: BatchedEnv,
}

fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// The task named `name` (`navigation`, `rendezvous`, `predator-prey`).
fn task_of(name: &str) -> PyResult<Task> {
    name.parse::<Task>().map_err(|_| {
        let known: Vec<&str> = Task::ALL.iter().map(|t| t.name()).collect();
        PyValueError::new_err(format!("unknown task {name:?}: use one of {known:?}"))
    })
}

/// The values of observation of `task` (its encoder's layout).
#[pyfunction]
pub fn observation_size(task: &str) -> PyResult<usize> {
    Ok(hcswarm_core::observation_size(task_of(task)?))
}

impl Batched {
    fn build(
        config: &TaskConfig,
        num_envs: usize,
        seed: u64,
        safety: bool,
    ) -> PyResult<BatchedEnv> {
        let env = BatchedEnv::new(config.clone(), num_envs, seed).map_err(value_error)?;
        Ok(if safety {
            env.with_safety(safety_config(config))
        } else {
            env
        })
    }

    /// `actions` as float32 values, refused whole (with what is wrong) unless it is a
    /// finite float32 array of shape `(B, N, 2)`.
    fn actions(&self, actions: &Bound<'_, PyAny>) -> PyResult<Vec<f32>> {
        let want = [self.num_envs, self.config.n_agents, 2];
        let array = actions.cast::<PyUntypedArray>().map_err(|_| {
            PyValueError::new_err(format!(
                "actions must be a numpy.ndarray of float32 with shape {want:?}, got {}",
                actions
                    .get_type()
                    .name()
                    .map_or_else(|_| "another type".to_owned(), |n| n.to_string())
            ))
        })?;
        if !array
            .dtype()
            .is_equiv_to(&numpy::dtype::<f32>(actions.py()))
        {
            return Err(PyValueError::new_err(format!(
                "actions must be float32, got {} (use .astype(numpy.float32))",
                array.dtype()
            )));
        }
        if array.shape() != want {
            return Err(PyValueError::new_err(format!(
                "actions must have shape (num_envs, agents, 2) = {want:?}, got {:?}",
                array.shape()
            )));
        }
        let typed = array.cast::<PyArray3<f32>>()?.try_readonly()?;
        let values: Vec<f32> = typed.as_array().iter().copied().collect();
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            let (n, k) = (self.config.n_agents, i % 2);
            return Err(PyValueError::new_err(format!(
                "actions[{}, {}, {k}] is {}: every action must be finite",
                i / (2 * n),
                i / 2 % n,
                values[i]
            )));
        }
        Ok(values)
    }

    fn obs_array<'py>(
        &self,
        py: Python<'py>,
        values: &[f32],
    ) -> PyResult<Bound<'py, PyArray3<f32>>> {
        let shape = (self.num_envs, self.config.n_agents, self.env.obs_dim());
        Ok(Array3::from_shape_vec(shape, values.to_vec())
            .map_err(value_error)?
            .into_pyarray(py))
    }
}

#[pymethods]
impl Batched {
    /// `num_envs` environments of `task` with `agents` robots each, seeded from `seed`;
    /// `safety` passes every action through each robot's safety filter.
    #[new]
    #[pyo3(signature = (task, agents, num_envs = 1, seed = 0, safety = false))]
    fn new(task: &str, agents: usize, num_envs: usize, seed: u64, safety: bool) -> PyResult<Self> {
        let config = TaskConfig::new(task_of(task)?, agents);
        let env = Self::build(&config, num_envs, seed, safety)?;
        Ok(Self {
            config,
            num_envs,
            safety,
            env,
        })
    }

    /// The task's name.
    #[getter]
    fn task(&self) -> &'static str {
        self.config.task.name()
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.num_envs
    }

    #[getter]
    fn agents(&self) -> usize {
        self.config.n_agents
    }

    #[getter]
    fn obs_dim(&self) -> usize {
        self.env.obs_dim()
    }

    #[getter]
    fn state_dim(&self) -> usize {
        self.env.state_dim()
    }

    /// Whether actions go through each robot's safety filter.
    #[getter]
    fn safety(&self) -> bool {
        self.safety
    }

    /// The task's configuration as JSON (every parameter and its value).
    #[getter]
    fn config_json(&self) -> String {
        serde_json::to_string(&self.config).unwrap_or_default()
    }

    /// Starts every environment's episodes again from `seed` (environment `b` from `seed`
    /// and `b`, as in the Rust `BatchedEnv`); the observations `(B, N, obs_dim)`.
    #[pyo3(signature = (seed = 0))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: u64) -> PyResult<Bound<'py, PyArray3<f32>>> {
        self.env = Self::build(&self.config, self.num_envs, seed, self.safety)?;
        self.obs_array(py, self.env.obs())
    }

    /// Starts every environment's next episode now (their own streams go on, as after a
    /// finished episode); the observations `(B, N, obs_dim)`.
    fn restart<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<f32>>> {
        self.env.restart_all();
        self.obs_array(py, self.env.obs())
    }

    /// The current observations `(B, N, obs_dim)`.
    fn observations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<f32>>> {
        self.obs_array(py, self.env.obs())
    }

    /// The global state `(B, state_dim)`, for centralised critics.
    fn state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let shape = (self.num_envs, self.env.state_dim());
        Ok(Array2::from_shape_vec(shape, self.env.state().to_vec())
            .map_err(value_error)?
            .into_pyarray(py))
    }

    /// One step of every environment: `actions` is float32 `(B, N, 2)` in [-1, 1]. Returns
    /// `(obs, rewards, terminated, truncated, info)`: observations `(B, N, obs_dim)`, the
    /// team's reward for every robot `(B, N)`, and per environment `(B,)` whether its
    /// episode was completed or hit the limit. `info` holds `final_obs` `(B, N, obs_dim)`
    /// (the last observation of an episode that ended) and the episode statistics `(B,)`
    /// of those that ended (`episode_done`, `episode_steps`, `episode_success`,
    /// `episode_return`, `episode_collisions`, `episode_distance_per_robot`). A bad
    /// `actions` raises ValueError and changes nothing.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
    ) -> PyResult<(
        Bound<'py, PyArray3<f32>>,
        Bound<'py, PyArray2<f32>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyDict>,
    )> {
        let actions = self.actions(actions)?;
        let env = &mut self.env;
        py.detach(|| env.step(&actions)).map_err(value_error)?;
        let (b, n) = (self.num_envs, self.config.n_agents);
        let outcomes = self.env.outcomes();
        let rewards = Array2::from_shape_fn((b, n), |(e, _)| outcomes[e].reward);
        let terminated = Array1::from_iter(outcomes.iter().map(|o| o.terminated));
        let truncated = Array1::from_iter(outcomes.iter().map(|o| o.truncated));
        let info = PyDict::new(py);
        info.set_item("final_obs", self.obs_array(py, self.env.final_obs())?)?;
        let infos = self.env.episode_infos();
        let stat = |f: &dyn Fn(&hcswarm_sim::EpisodeInfo) -> f32| {
            Array1::from_iter(infos.iter().map(|i| i.as_ref().map_or(0.0, f)))
        };
        info.set_item(
            "episode_done",
            Array1::from_iter(infos.iter().map(Option::is_some)).into_pyarray(py),
        )?;
        info.set_item(
            "episode_steps",
            Array1::from_iter(infos.iter().map(|i| i.as_ref().map_or(0, |i| i.steps)))
                .into_pyarray(py),
        )?;
        info.set_item(
            "episode_success",
            Array1::from_iter(infos.iter().map(|i| i.as_ref().is_some_and(|i| i.success)))
                .into_pyarray(py),
        )?;
        info.set_item(
            "episode_return",
            stat(&|i| i.episode_return).into_pyarray(py),
        )?;
        info.set_item(
            "episode_collisions",
            Array1::from_iter(infos.iter().map(|i| i.as_ref().map_or(0, |i| i.collisions)))
                .into_pyarray(py),
        )?;
        info.set_item(
            "episode_distance_per_robot",
            stat(&|i| i.distance_per_robot).into_pyarray(py),
        )?;
        Ok((
            self.obs_array(py, self.env.obs())?,
            rewards.into_pyarray(py),
            terminated.into_pyarray(py),
            truncated.into_pyarray(py),
            info,
        ))
    }

    /// What the safety filters did so far (`interventions`, `sidesteps`, `brakes`, ...),
    /// or None without them.
    fn filter_counts<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(counts) = self.env.filter_counts() else {
            return Ok(None);
        };
        let dict = PyDict::new(py);
        if let Ok(serde_json::Value::Object(fields)) = serde_json::to_value(counts) {
            for (k, v) in fields {
                dict.set_item(k, v.as_u64().unwrap_or_default())?;
            }
        }
        Ok(Some(dict))
    }

    /// Environment `index` drawn as an RGB image `(size, size, 3)` of uint8, by the
    /// simulator's own renderer.
    #[pyo3(signature = (index = 0, size = 360))]
    fn render<'py>(
        &self,
        py: Python<'py>,
        index: usize,
        size: u32,
    ) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let env = self.env.envs().get(index).ok_or_else(|| {
            PyValueError::new_err(format!(
                "index {index} is beyond the {} environments",
                self.num_envs
            ))
        })?;
        let mut recording = Recording::new(env);
        recording.push(env);
        let rgb = recording
            .frame_rgb(0, size)
            .ok_or_else(|| PyValueError::new_err(format!("cannot draw at size {size}")))?;
        let side = size as usize;
        Ok(Array3::from_shape_vec((side, side, 3), rgb)
            .map_err(value_error)?
            .into_pyarray(py))
    }

    fn __repr__(&self) -> String {
        format!(
            "BatchedEnv(task={:?}, agents={}, num_envs={}, safety={})",
            self.config.task.name(),
            self.config.n_agents,
            self.num_envs,
            if self.safety { "True" } else { "False" }
        )
    }
}
