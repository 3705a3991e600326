//! The trainer end to end on the real simulator: learning happens, checkpoints resume, and
//! the exported bundle runs in tract with the trainer's outputs.

use burn::optim::AdamConfig;
use burn::tensor::{Device, Tensor, TensorData};
use hcswarm_bundle::read_bundle;
use hcswarm_core::Task;
use hcswarm_sim::evaluate;
use hcswarm_train::checkpoint::{CHECKPOINT_FILE, Checkpoint};
use hcswarm_train::eval::CheckpointPolicy;
use hcswarm_train::export::{BundleId, export_bundle};
use hcswarm_train::nets::{Actor, to_vec};
use hcswarm_train::run::train;
use hcswarm_train::task_config;
use hcswarm_train::{TrainConfig, Trainer};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tract_onnx::prelude::*;

fn device() -> Device {
    Device::flex().autodiff()
}

fn small(task: Task, steps: u64) -> TrainConfig {
    TrainConfig {
        task,
        agents: 3,
        envs: 8,
        rollout: 16,
        steps,
        epochs: 2,
        eval_episodes: 2,
        checkpoint_every: 2,
        ..TrainConfig::default()
    }
}

#[test]
fn short_rendezvous_run_beats_the_untrained_policy() {
    // About 120k env-steps: well under a minute with the test profile.
    let config = TrainConfig {
        steps: 30 * 64 * 64,
        ..TrainConfig::default()
    };
    let task = task_config(&config);
    let untrained = Trainer::new(config.clone(), device()).unwrap();
    let before = Checkpoint::of(&untrained).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let summary = train(config.clone(), dir.path(), false, device(), &mut |_, _| {}).unwrap();
    let after = Checkpoint::load(dir.path()).unwrap();
    let episodes = 10;
    let eval = |ckpt: &Checkpoint| {
        let mut policy = CheckpointPolicy::new(ckpt);
        evaluate(&mut policy, "test", task.clone(), episodes, 77, false)
            .unwrap()
            .stats
    };
    let (b, a) = (eval(&before), eval(&after));
    eprintln!(
        "untrained: {b:?}\ntrained: {a:?}\nrun: {:.1} s",
        summary.wall_s
    );
    assert!(
        a.return_mean > b.return_mean + 2.0,
        "mean episode return {} after training, {} before",
        a.return_mean,
        b.return_mean
    );
    assert!(
        a.success_rate >= 0.8,
        "success {} after training",
        a.success_rate
    );
    assert!(
        a.steps_mean < b.steps_mean,
        "steps {} after vs {} before",
        a.steps_mean,
        b.steps_mean
    );
}

#[test]
fn exported_actor_matches_the_burn_forward_pass_in_tract() {
    let dir = tempfile::tempdir().unwrap();
    let config = small(Task::Navigation, 8 * 16 * 2);
    let summary = train(config, dir.path(), false, device(), &mut |_, _| {}).unwrap();
    let ckpt = Checkpoint::load(dir.path()).unwrap();

    // The manifest matches the files (read_bundle checks every SHA-256) and the run.
    let files = read_bundle(&summary.bundle_dir).unwrap();
    let m = &files.manifest;
    assert_eq!(m.task, Task::Navigation);
    assert_eq!(m.algorithm, "mappo");
    assert_eq!((m.history, m.actors, m.consensus.clone()), (1, 1, None));
    assert_eq!(m.training.steps, ckpt.env_steps);
    assert_eq!(m.files.keys().collect::<Vec<_>>(), vec!["actor.onnx"]);
    assert!(m.training.evaluation.is_some());
    let obs_dim = m.observation.size;

    let batch = 64;
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let input: Vec<f32> = (0..batch * obs_dim)
        .map(|_| rng.random_range(-2.0..2.0))
        .collect();
    let plain = Device::flex();
    let actor = Actor::from_parts(&ckpt.actor_mlp(), &ckpt.log_std, 0, &plain);
    let burn_out = to_vec(actor.act(Tensor::<2>::from_data(
        TensorData::new(input.clone(), [batch, obs_dim]),
        &plain,
    )));

    let model = tract_onnx::onnx()
        .model_for_path(summary.bundle_dir.join("actor.onnx"))
        .unwrap()
        .with_input_fact(0, f32::fact([batch, obs_dim]).into())
        .unwrap()
        .into_optimized()
        .unwrap()
        .into_runnable()
        .unwrap();
    let x = tract_ndarray::Array2::from_shape_vec((batch, obs_dim), input).unwrap();
    let out = model
        .run(tvec![tract_onnx::prelude::Tensor::from(x).into()])
        .unwrap();
    let tract_out: Vec<f32> = out[0]
        .to_plain_array_view::<f32>()
        .unwrap()
        .iter()
        .copied()
        .collect();
    assert_eq!(tract_out.len(), burn_out.len());
    let worst = tract_out
        .iter()
        .zip(&burn_out)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst <= 1e-5, "largest difference {worst}");
    // The actions are not trivially zero (the comparison means something).
    assert!(burn_out.iter().any(|v| v.abs() > 1e-3));
}

#[test]
fn resume_continues_from_the_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let first = small(Task::Rendezvous, 8 * 16 * 2);
    train(first.clone(), dir.path(), false, device(), &mut |_, _| {}).unwrap();
    let saved = Checkpoint::load(&dir.path().join(CHECKPOINT_FILE)).unwrap();
    assert_eq!((saved.update, saved.env_steps), (2, 256));

    // A second run into the same directory without --resume is refused.
    let err = train(first.clone(), dir.path(), false, device(), &mut |_, _| {}).unwrap_err();
    assert!(err.to_string().contains("--resume"), "{err}");

    // Resuming restores the weights exactly, and the optimiser state: two restores step to
    // the same weights, and a restore with fresh optimisers steps elsewhere.
    let longer = TrainConfig {
        steps: 8 * 16 * 4,
        ..first.clone()
    };
    let restored = |fresh_optimisers: bool| {
        let mut state = saved.clone().into_state(&device()).unwrap();
        if fresh_optimisers {
            state.actor_optims = vec![AdamConfig::new().with_epsilon(first.adam_eps).init()];
            state.critic_optim = AdamConfig::new().with_epsilon(first.adam_eps).init();
        }
        Trainer::from_parts(longer.clone(), device(), state).unwrap()
    };
    let again = Checkpoint::of(&restored(false)).unwrap();
    assert_eq!(again.actor, saved.actor);
    assert_eq!(again.critic, saved.critic);
    assert_eq!(again.value_norm, saved.value_norm);
    let stepped = |fresh| {
        let mut t = restored(fresh);
        t.step().unwrap();
        Checkpoint::of(&t).unwrap().actor
    };
    let (a, b, fresh) = (stepped(false), stepped(false), stepped(true));
    assert!(a == b, "a resumed run is deterministic");
    assert!(a != fresh, "the optimiser's moments were restored and used");

    let mut updates = Vec::new();
    train(longer, dir.path(), true, device(), &mut |m, _| {
        updates.push(m.update)
    })
    .unwrap();
    assert_eq!(updates, vec![3, 4]);
    let resumed = Checkpoint::load(dir.path()).unwrap();
    assert_eq!(resumed.update, 4);
    assert_ne!(resumed.actor, saved.actor, "training went on");
    let csv = std::fs::read_to_string(dir.path().join("metrics.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 4, "header and one row per update");

    // Resuming with other networks is refused with the reason.
    let other = TrainConfig {
        hidden: vec![32],
        steps: 8 * 16 * 6,
        ..small(Task::Rendezvous, 0)
    };
    let err = train(other, dir.path(), true, device(), &mut |_, _| {}).unwrap_err();
    assert!(err.to_string().contains("differs"), "{err}");
}

#[test]
fn same_seed_same_run() {
    let run = |seed| {
        let mut t = Trainer::new(
            TrainConfig {
                seed,
                ..small(Task::PredatorPrey, 8 * 16 * 2)
            },
            device(),
        )
        .unwrap();
        t.step().unwrap();
        t.step().unwrap();
        Checkpoint::of(&t).unwrap().actor
    };
    assert_eq!(run(3), run(3));
    assert_ne!(run(3), run(4));
}

#[test]
fn export_with_a_chosen_name_and_version() {
    let dir = tempfile::tempdir().unwrap();
    let t = Trainer::new(small(Task::PredatorPrey, 128), device()).unwrap();
    let ckpt = Checkpoint::of(&t).unwrap();
    let id = BundleId {
        name: "pp".into(),
        version: "7".into(),
    };
    let out = dir.path().join("pp/7");
    let m = export_bundle(&ckpt, &out, &id, &[]).unwrap();
    assert_eq!((m.name.as_str(), m.version.as_str()), ("pp", "7"));
    assert_eq!(read_bundle(&out).unwrap().manifest, m);
    let bad = BundleId {
        name: "no/slash".into(),
        version: "1".into(),
    };
    assert!(export_bundle(&ckpt, &dir.path().join("x"), &bad, &[]).is_err());
}

#[test]
fn the_prey_curriculum_eases_the_task_and_hands_it_back_by_its_end() {
    let dir = tempfile::tempdir().unwrap();
    let config = TrainConfig {
        curriculum: hcswarm_train::CurriculumConfig {
            prey_speed_start: 0.5,
            prey_in_sight_start: 1.0,
            until: 0.5,
        },
        ..small(Task::PredatorPrey, 8 * 16 * 4)
    };
    let mut eased = Vec::new();
    train(config.clone(), dir.path(), false, device(), &mut |m, _| {
        eased.push((m.prey_speed, m.prey_in_sight_share))
    })
    .unwrap();
    let task = f64::from(task_config(&config).prey_speed_fraction);
    // Updates start at progress 0, 1/4, 2/4 and 3/4 of the run.
    let expected = [
        (0.5, 1.0),
        (0.5 + (task - 0.5) * 0.5, 0.5),
        (task, 0.0),
        (task, 0.0),
    ];
    for (got, want) in eased.iter().zip(expected) {
        assert!(
            (got.0 - want.0).abs() < 1e-6 && (got.1 - want.1).abs() < 1e-6,
            "eased {eased:?}, expected {expected:?}"
        );
    }
    let csv = std::fs::read_to_string(dir.path().join("metrics.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let column = |name: &str| header.iter().position(|c| *c == name).unwrap();
    let first: Vec<&str> = csv.lines().nth(1).unwrap().split(',').collect();
    assert_eq!(
        first[column("prey_speed")],
        "0.5",
        "metrics.csv records the curriculum"
    );
    assert_eq!(first[column("prey_in_sight_share")], "1");
    // Evaluation and the bundle's figures run the task itself (`task_config`), never the
    // curriculum's prey.
    let own = hcswarm_sim::TaskConfig::new(Task::PredatorPrey, 3).prey_speed_fraction;
    assert_eq!(task_config(&config).prey_speed_fraction, own);
}

#[test]
fn a_run_another_process_trains_is_refused_and_left_alone() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    std::fs::create_dir(&run).unwrap();
    // Another trainer's lock: a separate open of the same file conflicts as another process's.
    let held = hcswarm_train::run::lock_run(&run).unwrap();
    assert!(hcswarm_train::run::is_training(&run));
    let config = small(Task::Rendezvous, 8 * 16);
    let err = train(config.clone(), &run, true, device(), &mut |_, _| {}).unwrap_err();
    assert!(
        err.to_string()
            .contains("another process is training this run"),
        "{err}"
    );
    assert!(!run.join(CHECKPOINT_FILE).exists() && !run.join("config.toml").exists());
    // Its end (however it ends) releases the run.
    drop(held);
    assert!(!hcswarm_train::run::is_training(&run));
    train(config, &run, true, device(), &mut |_, _| {}).unwrap();
    assert!(run.join(CHECKPOINT_FILE).exists());
    assert!(
        !hcswarm_train::run::is_training(&run),
        "released when the run returns"
    );
}
