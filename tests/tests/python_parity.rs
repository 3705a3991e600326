//! The trajectory the Python package's parity test replays (`python/tests/data/parity.json`):
//! the Rust `BatchedEnv` stepped with seeded actions, through the filter. This test re-runs
//! the file's actions and checks every step against it, so the file cannot go stale; with
//! `HCSWARM_WRITE_PARITY=1` it writes the file instead.

use hcswarm_core::Task;
use hcswarm_sim::{BatchedEnv, TaskConfig, safety_config};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{Value, json};
use std::path::Path;

const STEPS: usize = 30;

fn golden() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../python/tests/data/parity.json")
}

fn trajectory(actions: &[Vec<f32>]) -> Value {
    let config = TaskConfig::new(Task::Navigation, 3);
    let mut env = BatchedEnv::new(config.clone(), 2, 5)
        .unwrap()
        .with_safety(safety_config(&config));
    let mut steps = vec![json!({ "obs": env.obs() })];
    for a in actions {
        env.step(a).unwrap();
        let outcomes = env.outcomes();
        steps.push(json!({
            "actions": a,
            "obs": env.obs(),
            "rewards": outcomes.iter().map(|o| o.reward).collect::<Vec<_>>(),
            "terminated": outcomes.iter().map(|o| o.terminated).collect::<Vec<_>>(),
            "truncated": outcomes.iter().map(|o| o.truncated).collect::<Vec<_>>(),
        }));
    }
    json!({
        "task": "navigation", "agents": 3, "num_envs": 2, "seed": 5, "safety": true,
        "steps": steps,
    })
}

#[test]
fn the_python_parity_trajectory_is_the_rust_environments() {
    if std::env::var_os("HCSWARM_WRITE_PARITY").is_some() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let actions: Vec<Vec<f32>> = (0..STEPS)
            .map(|_| {
                (0..2 * 3 * 2)
                    .map(|_| rng.random_range(-1.0..1.0))
                    .collect()
            })
            .collect();
        let file = golden();
        std::fs::create_dir_all(file.parent().unwrap()).unwrap();
        std::fs::write(&file, serde_json::to_string(&trajectory(&actions)).unwrap()).unwrap();
    }
    let stored: Value = serde_json::from_str(&std::fs::read_to_string(golden()).unwrap()).unwrap();
    let actions: Vec<Vec<f32>> = stored["steps"]
        .as_array()
        .unwrap()
        .iter()
        .skip(1)
        .map(|s| serde_json::from_value(s["actions"].clone()).unwrap())
        .collect();
    assert_eq!(actions.len(), STEPS);
    let again = trajectory(&actions);
    assert_eq!(
        again, stored,
        "the Rust environment no longer gives the stored trajectory"
    );
}
