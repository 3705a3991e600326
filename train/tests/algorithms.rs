//! HAPPO and HC-MARL end to end: they learn, their bundles run in tract with the trainer's
//! outputs (HC-MARL's classes exactly, on histories that cross episode starts), their
//! checkpoints resume, and the consensus neither collapses nor carries information at K = 1.

use burn::tensor::Device;
use hcswarm_core::{ObservationHistory, Task};
use hcswarm_sim::BatchedEnv;
use hcswarm_sim::evaluate;
use hcswarm_train::checkpoint::Checkpoint;
use hcswarm_train::config::Algorithm;
use hcswarm_train::eval::CheckpointPolicy;
use hcswarm_train::run::train;
use hcswarm_train::{ConsensusConfig, TrainConfig, Trainer, task_config};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tract_onnx::prelude::*;

fn device() -> Device {
    Device::flex().autodiff()
}

fn small(algo: Algorithm, steps: u64) -> TrainConfig {
    TrainConfig {
        algo,
        task: Task::Rendezvous,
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

/// Trains `config` for its steps and checks the trained policy against the untrained one.
fn learns(config: TrainConfig) {
    let task = task_config(&config);
    let before = Checkpoint::of(&Trainer::new(config.clone(), device()).unwrap()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let summary = train(config.clone(), dir.path(), false, device(), &mut |_, _| {}).unwrap();
    let after = Checkpoint::load(dir.path()).unwrap();
    let eval = |ckpt: &Checkpoint| {
        let mut policy = CheckpointPolicy::new(ckpt);
        evaluate(&mut policy, "test", task.clone(), 10, 77, false)
            .unwrap()
            .stats
    };
    let (b, a) = (eval(&before), eval(&after));
    eprintln!(
        "{}: untrained {b:?}\ntrained {a:?}\nrun {:.1} s",
        config.algo.name(),
        summary.wall_s
    );
    assert!(
        a.return_mean > b.return_mean + 2.0,
        "mean episode return {} after training, {} before",
        a.return_mean,
        b.return_mean
    );
    assert!(a.success_rate >= 0.8, "success {}", a.success_rate);
}

#[test]
fn short_happo_run_learns_rendezvous() {
    learns(TrainConfig {
        algo: Algorithm::Happo,
        steps: 30 * 64 * 64,
        ..TrainConfig::default()
    });
}

#[test]
fn short_hcmarl_run_learns_rendezvous() {
    learns(TrainConfig {
        algo: Algorithm::Hcmarl,
        steps: 30 * 64 * 64,
        ..TrainConfig::default()
    });
}

/// Observations of 3 robots over 40 steps of random actions, split into two episodes at step
/// 17 (the history rule restarts there), as `(episode, step, [N * obs_dim])`.
fn observation_stream(task: Task) -> Vec<(u64, u64, Vec<f32>)> {
    let mut env = BatchedEnv::new(hcswarm_sim::TaskConfig::new(task, 3), 1, 9).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    (0..40u64)
        .map(|t| {
            let obs = env.obs().to_vec();
            let actions: Vec<f32> = (0..6).map(|_| rng.random_range(-1.0..1.0)).collect();
            env.step(&actions).unwrap();
            if t < 17 {
                (1, t, obs)
            } else {
                (2, t - 17, obs)
            }
        })
        .collect()
}

fn runnable(path: &std::path::Path, facts: &[Vec<usize>]) -> std::sync::Arc<TypedRunnableModel> {
    let mut model = tract_onnx::onnx().model_for_path(path).unwrap();
    for (i, shape) in facts.iter().enumerate() {
        model = model
            .with_input_fact(i, f32::fact(shape.clone()).into())
            .unwrap();
    }
    model.into_optimized().unwrap().into_runnable().unwrap()
}

fn tensor(shape: &[usize], values: Vec<f32>) -> TValue {
    tract_onnx::prelude::Tensor::from_shape(shape, &values)
        .unwrap()
        .into()
}

fn floats(t: &TValue) -> Vec<f32> {
    t.to_plain_array_view::<f32>()
        .unwrap()
        .iter()
        .copied()
        .collect()
}

fn worst(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// Trains `config` (HC-MARL) briefly, exports it, and checks the bundle's consensus and
/// actor reproduce the trainer's in tract over episodes; the classes and consensus vectors
/// tract gave.
fn hcmarl_parity(config: TrainConfig) -> (std::collections::BTreeSet<u8>, Vec<Vec<f32>>) {
    let dir = tempfile::tempdir().unwrap();
    let summary = train(config.clone(), dir.path(), false, device(), &mut |_, _| {}).unwrap();
    let ckpt = Checkpoint::load(dir.path()).unwrap();
    let files = hcswarm_bundle::read_bundle(&summary.bundle_dir).unwrap();
    let m = &files.manifest;
    let cc = &config.consensus;
    let (n, h, od, c) = (3, cc.history(), m.observation.size, cc.size);
    assert_eq!(m.algorithm, "hcmarl");
    assert_eq!(m.history, h);
    let spec = m.consensus.clone().unwrap();
    assert_eq!(
        (spec.size, spec.layers, spec.classes, spec.stride),
        (cc.size, cc.layers, cc.classes, cc.stride)
    );
    let consensus = runnable(
        &summary.bundle_dir.join("consensus.onnx"),
        &[vec![n, h, od]],
    );
    let actor = runnable(
        &summary.bundle_dir.join("actor.onnx"),
        &[vec![n, od], vec![n, c]],
    );

    let nets = ckpt.acting();
    let mut histories = vec![ObservationHistory::new(); n];
    let mut seen_classes = std::collections::BTreeSet::new();
    let mut consensus_vectors = Vec::new();
    for (episode, step, obs) in observation_stream(Task::Rendezvous) {
        let mut flat = Vec::new();
        for (i, history) in histories.iter_mut().enumerate() {
            history.push(episode, step, &obs[i * od..(i + 1) * od], h);
            history.extend_into(&mut flat);
        }
        let trainer_out = nets.act(&obs, &flat, n, n);
        let out = consensus.run(tvec![tensor(&[n, h, od], flat)]).unwrap();
        let classes: Vec<u8> = out[1]
            .to_plain_array_view::<i64>()
            .unwrap()
            .iter()
            .map(|&k| k as u8)
            .collect();
        assert_eq!(classes, trainer_out.classes, "classes at {episode}/{step}");
        seen_classes.extend(classes.iter().copied());
        let c_att = floats(&out[0]);
        consensus_vectors.push(c_att.clone());
        let d = worst(&c_att, &trainer_out.consensus);
        assert!(d <= 1e-5, "consensus differs by {d} at {episode}/{step}");
        let action = actor
            .run(tvec![tensor(&[n, od], obs.clone()), out[0].clone()])
            .unwrap();
        let d = worst(&floats(&action[0]), &trainer_out.means);
        assert!(d <= 1e-5, "actions differ by {d} at {episode}/{step}");
    }
    (seen_classes, consensus_vectors)
}

#[test]
fn hcmarl_bundle_reproduces_the_trainer_in_tract_across_episode_starts() {
    // The orthogonal start, so `c_att` is of order one and the 1e-5 comparison bites (the
    // default zero start leaves it near 0 after a few updates); the export is the same.
    let mut config = small(Algorithm::Hcmarl, 8 * 16 * 3);
    config.consensus.zero_output = false;
    let (classes, _) = hcmarl_parity(config);
    assert!(
        classes.len() > 1,
        "the comparison should see more than one class"
    );
}

#[test]
fn the_controls_train_and_export_bundles_that_match_the_trainer() {
    // One class: the consensus tract computes is one constant vector.
    let mut constant = small(Algorithm::Hcmarl, 8 * 16 * 3);
    constant.consensus.classes = 1;
    let (classes, vectors) = hcmarl_parity(constant);
    assert_eq!(classes.into_iter().collect::<Vec<_>>(), [0]);
    assert!(
        vectors.iter().all(|v| worst(v, &vectors[0]) == 0.0),
        "K = 1 must give one consensus"
    );
    // Frozen random students: still a function of the history, several classes.
    let mut frozen = small(Algorithm::Hcmarl, 8 * 16 * 3);
    frozen.consensus.frozen_students = true;
    let (classes, _) = hcmarl_parity(frozen);
    assert!(
        classes.len() > 1,
        "frozen students still hash histories into classes"
    );
}

#[test]
fn happo_bundle_has_one_actor_per_agent_index_matching_the_trainer() {
    let dir = tempfile::tempdir().unwrap();
    let config = small(Algorithm::Happo, 8 * 16 * 3);
    let summary = train(config, dir.path(), false, device(), &mut |_, _| {}).unwrap();
    let ckpt = Checkpoint::load(dir.path()).unwrap();
    let files = hcswarm_bundle::read_bundle(&summary.bundle_dir).unwrap();
    let m = &files.manifest;
    assert_eq!((m.algorithm.as_str(), m.actors, m.history), ("happo", 3, 1));
    let od = m.observation.size;
    let nets = ckpt.acting();
    let stream = observation_stream(Task::Rendezvous);
    let (_, _, obs) = &stream[5];
    let trainer_out = nets.act(obs, &[], 3, 3);
    let mut distinct = Vec::new();
    for i in 0..3 {
        let actor = runnable(
            &summary.bundle_dir.join(format!("actor_{i}.onnx")),
            &[vec![1, od]],
        );
        let out = actor
            .run(tvec![tensor(&[1, od], obs[i * od..(i + 1) * od].to_vec())])
            .unwrap();
        let action = floats(&out[0]);
        let d = worst(&action, &trainer_out.means[i * 2..i * 2 + 2]);
        assert!(d <= 1e-5, "actor {i} differs by {d}");
        // Each agent's own actor, not one shared: on agent 0's observation they disagree.
        let probe = actor
            .run(tvec![tensor(&[1, od], obs[..od].to_vec())])
            .unwrap();
        distinct.push(floats(&probe[0]));
    }
    assert!(worst(&distinct[0], &distinct[1]) > 1e-6 && worst(&distinct[1], &distinct[2]) > 1e-6);
}

#[test]
fn hcmarl_and_happo_checkpoints_resume_their_whole_state() {
    for algo in [Algorithm::Hcmarl, Algorithm::Happo] {
        let dir = tempfile::tempdir().unwrap();
        let config = small(algo, 8 * 16 * 2);
        train(config.clone(), dir.path(), false, device(), &mut |_, _| {}).unwrap();
        let ckpt = Checkpoint::load(dir.path()).unwrap();
        let restored = Trainer::from_parts(
            config.clone(),
            device(),
            ckpt.clone().into_state(&device()).unwrap(),
        )
        .unwrap();
        let again = Checkpoint::of(&restored).unwrap();
        assert_eq!(again.more_actors.len(), config.actor_count() - 1);
        for (a, b) in ckpt.more_actors.iter().zip(&again.more_actors) {
            assert_eq!(a.mean, b.mean);
            assert_eq!(a.log_std, b.log_std);
        }
        match (&ckpt.consensus, &again.consensus) {
            (Some(a), Some(b)) => {
                assert_eq!(a.students, b.students);
                assert_eq!(a.teachers, b.teachers);
                assert_eq!(a.centers, b.centers);
                assert_eq!(a.attention, b.attention);
            }
            (None, None) => assert_eq!(algo, Algorithm::Happo),
            other => panic!("consensus lost on resume: {other:?}"),
        }
        // And it continues: a longer run resumes from the saved updates.
        let longer = TrainConfig {
            steps: 8 * 16 * 3,
            ..config
        };
        let summary = train(longer, dir.path(), true, device(), &mut |_, _| {}).unwrap();
        assert_eq!(summary.updates, 3);
    }
}

#[test]
fn consensus_uses_several_classes_agreeing_above_chance() {
    let run = |classes: usize, updates: u64| {
        let config = TrainConfig {
            algo: Algorithm::Hcmarl,
            steps: updates * 64 * 64,
            consensus: ConsensusConfig {
                classes,
                ..ConsensusConfig::default()
            },
            ..TrainConfig::default()
        };
        let mut trainer = Trainer::new(config, device()).unwrap();
        let mut last = None;
        while !trainer.finished() {
            last = Some(trainer.step().unwrap());
        }
        (trainer, last.unwrap())
    };
    // Agreement starts at chance and rises as the builders learn (0.39 against 0.32 by chance
    // after 60 updates in the Rendezvous-3 runs of docs/results/training-notebook.md, "The first
    // comparison: MAPPO, HAPPO and HC-MARL", 0.69 against 0.31 at 2M steps); the margin asked
    // here leaves room for another machine's floating point.
    let (_, m) = run(4, 60);
    eprintln!("K = 4: {:?}", m.layers);
    assert!(m.classes_used > 1.0, "collapsed: {:?}", m.layers);
    assert!(
        m.agreement > m.agreement_chance + 0.02,
        "agreement {} vs chance {}",
        m.agreement,
        m.agreement_chance
    );
}
