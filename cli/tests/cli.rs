//! The `hcswarm` binary as a user runs it.

mod support;

use std::process::Command;
use support::{Proc, first_episode};

fn hcswarm(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_hcswarm"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn assert_success(out: &std::process::Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn every_subcommand_documents_its_defaults() {
    for sub in [
        "demo",
        "sim",
        "sim-node",
        "runtime",
        "policy-server",
        "models",
        "train",
        "eval",
        "export",
        "plot",
        "experiment",
        "zenoh-router",
    ] {
        // Every nested subcommand must build (clap checks argument names when it does).
        if sub == "models" {
            for nested in [
                "list", "push", "activate", "rollback", "delete", "import", "fixture",
            ] {
                let out = hcswarm(&[sub, nested, "--help"]);
                assert!(
                    out.status.success(),
                    "models {nested} --help: {}",
                    String::from_utf8_lossy(&out.stderr)
                );
            }
        }
        let out = hcswarm(&[sub, "--help"]);
        assert!(out.status.success());
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(
            text.contains("[default:"),
            "{sub} --help lists no defaults:\n{text}"
        );
    }
}

#[test]
fn sim_reports_figures_as_json() {
    let out = hcswarm(&[
        "sim",
        "--task",
        "rendezvous",
        "--agents",
        "3",
        "--episodes",
        "4",
        "--safety",
        "--json",
    ]);
    assert_success(&out);
    let rows: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // Both ways, on the same starts: without the filter, then through it.
    assert_eq!(rows.as_array().unwrap().len(), 2, "{rows}");
    for (row, safety) in rows.as_array().unwrap().iter().zip([false, true]) {
        assert_eq!(row["task"], "rendezvous");
        assert_eq!(row["safety"], safety);
        assert_eq!(row["stats"]["episodes"], 4);
        let success = row["stats"]["success_rate"].as_f64().unwrap();
        assert!(success >= 0.75, "the local baseline should gather: {row}");
    }
    assert!(rows[0]["filter"].is_null());
    assert_eq!(rows[1]["stats"]["collisions_mean"], 0.0);
    assert!(rows[1]["filter"]["ticks"].as_u64().unwrap() > 0);
}

#[test]
fn bad_arguments_fail_with_a_clear_message() {
    let out = hcswarm(&["sim", "--task", "tag"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("unknown task \"tag\""), "{err}");
    let out = hcswarm(&["sim", "--agents", "0"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("n_agents must be at least 1"), "{err}");
}

#[test]
fn demo_runs_the_whole_stack_over_zenoh() {
    // Simulator node, policy server with the bundled model, one runtime per robot: the
    // README's first command, lock-step, two episodes.
    let dir = tempfile::tempdir().unwrap();
    let out = hcswarm(&[
        "demo",
        "--out",
        dir.path().to_str().unwrap(),
        "--episodes",
        "2",
        "--picture-size",
        "64",
    ]);
    assert_success(&out);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("episode 1: completed"), "{stdout}");
    let gif = std::fs::read(dir.path().join("navigation-3-stack.gif")).unwrap();
    assert_eq!(&gif[..6], b"GIF89a");
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("summary.json")).unwrap()).unwrap();
    let episodes = summary["episodes"].as_array().unwrap();
    assert_eq!(episodes.len(), 2);
    for e in episodes {
        assert_eq!(e["success"], true, "{summary}");
        assert_eq!(e["collisions"], 0, "{summary}");
        assert_eq!(e["late_ticks"], 0, "{summary}");
    }
    // Every robot ran every tick and reported its loop's latency.
    let steps: u64 = episodes.iter().map(|e| e["steps"].as_u64().unwrap()).sum();
    assert_eq!(summary["robot_ticks"].as_u64().unwrap(), 3 * steps);
    assert_eq!(summary["stopped_robot_ticks"], 0);
    // Every observation reached the policy server and was answered, in time.
    let messages = &summary["messages"];
    assert_eq!(messages["observations_sent"], summary["robot_ticks"]);
    assert_eq!(messages["received_by_server"], summary["robot_ticks"]);
    assert_eq!(messages["answered"], summary["robot_ticks"]);
    assert_eq!(messages["late_answers"], 0);
    assert_eq!(messages["dropped_by_server"], serde_json::json!({}));
    assert!(stdout.contains("received by the policy server"), "{stdout}");
    let latency = summary["latency"].as_object().unwrap();
    assert_eq!(latency.len(), 3);
    for stages in latency.values() {
        let names: Vec<&str> = stages
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s["stage"].as_str().unwrap())
            .collect();
        assert!(
            names.contains(&"policy") && names.contains(&"total"),
            "{names:?}"
        );
    }
}

/// Taken by the tests whose robots run on the wall clock (the failover tests) and by the
/// heaviest lock-step run, so they never share the cores: a 20-robot lock-step demo takes
/// both of a 2-core CI machine's for seconds, and a real-time robot beside it missed a
/// percept and stopped for a tick.
static WALL_CLOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn wall_clock_turn() -> std::sync::MutexGuard<'static, ()> {
    WALL_CLOCK
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

#[test]
fn a_lock_step_demo_of_a_shared_session_repeats_itself() {
    let _turn = wall_clock_turn();
    // Twenty robots share one session and reach the policy server in batches whose size
    // varies from run to run; the server infers each robot on its own in lock-step, so the
    // batching cannot change a bit and two runs are the same episode (before, the same seed
    // ended in 643 and 524 steps).
    let run = || {
        let dir = tempfile::tempdir().unwrap();
        let out = hcswarm(&[
            "demo",
            "--agents",
            "20",
            "--episodes",
            "1",
            "--seed",
            "3",
            "--picture-size",
            "32",
            "--out",
            dir.path().to_str().unwrap(),
        ]);
        assert_success(&out);
        let summary: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.path().join("summary.json")).unwrap())
                .unwrap();
        assert_eq!(summary["stopped_robot_ticks"], 0, "{summary}");
        (
            summary["episodes"].clone(),
            summary["interventions"].clone(),
        )
    };
    assert_eq!(run(), run());
}

#[test]
fn the_stack_matches_the_in_process_evaluation_episode_for_episode() {
    // Same bundle, same seeds, same filter: through Zenoh, the policy server and one runtime
    // per robot, the episodes are the ones `hcswarm eval --safety` runs in one process. The
    // tolerance is zero: lock-step makes the stack deterministic as long as no robot was
    // stopped for a missed action deadline (1 s here), which the summary reports. The HC-MARL
    // bundle checks the consensus path too: the server's histories (one per robot, restarted
    // by each new episode) against eval's. Eleven robots on one session check a crowd, where
    // the filter acts on most ticks and a last-bit difference in the wheel commands would
    // grow into another episode (it did, 377 steps against 388, before the runtime took the
    // simulator's path from filtered velocity to wheels).
    for (task, bundle, agents, episodes) in [
        ("navigation", "mappo-navigation-3/3", "3", "3"),
        ("rendezvous", "hcmarl-rendezvous-3/1", "3", "3"),
        ("navigation", "mappo-navigation-3/3", "11", "1"),
    ] {
        let bundle = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../models")
            .join(bundle);
        let dir = tempfile::tempdir().unwrap();
        let out = hcswarm(&[
            "demo",
            "--task",
            task,
            "--bundle",
            bundle.to_str().unwrap(),
            "--out",
            dir.path().to_str().unwrap(),
            "--agents",
            agents,
            "--episodes",
            episodes,
            "--seed",
            "7",
        ]);
        assert_success(&out);
        let summary: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.path().join("summary.json")).unwrap())
                .unwrap();
        assert_eq!(summary["stopped_robot_ticks"], 0, "{summary}");
        let stack: Vec<f64> = summary["episodes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| e["steps"].as_f64().unwrap())
            .collect();
        let pictures = dir.path().join("pictures");
        let eval = hcswarm(&[
            "eval",
            bundle.to_str().unwrap(),
            "--agents",
            agents,
            "--episodes",
            episodes,
            "--seed",
            "7",
            "--safety",
            "--json",
            "--record",
            pictures.to_str().unwrap(),
        ]);
        assert_success(&eval);
        for file in ["", "-trajectory", "-last"] {
            let ext = match file {
                "" => "gif",
                "-trajectory" => "svg",
                _ => "png",
            };
            let path = pictures.join(format!("{task}-{agents}{file}.{ext}"));
            assert!(
                std::fs::metadata(&path).is_ok_and(|m| m.len() > 0),
                "eval --record wrote no {}",
                path.display()
            );
        }
        let reports: serde_json::Value = serde_json::from_slice(&eval.stdout).unwrap();
        let filtered = &reports[1];
        assert_eq!(filtered["safety"], true);
        let mean = stack.iter().sum::<f64>() / stack.len() as f64;
        assert_eq!(
            mean,
            filtered["steps_mean"].as_f64().unwrap(),
            "{task}, {agents} robots: stack {stack:?} vs {filtered}"
        );
        // The filters stepped in as often.
        assert_eq!(
            summary["interventions"], filtered["filter"]["interventions"],
            "{task}, {agents} robots: {summary} vs {filtered}"
        );
        assert_eq!(filtered["success_rate"], 1.0, "{task}");
    }
}

#[test]
fn demo_in_process_writes_every_task() {
    let dir = tempfile::tempdir().unwrap();
    let out = hcswarm(&[
        "demo",
        "--in-process",
        "--out",
        dir.path().to_str().unwrap(),
        "--episodes",
        "1",
        "--in-process-agents",
        "3",
        "--picture-size",
        "64",
    ]);
    assert_success(&out);
    for task in ["predator-prey", "rendezvous", "navigation"] {
        let gif = std::fs::read(dir.path().join(format!("{task}-3.gif"))).unwrap();
        assert_eq!(&gif[..6], b"GIF89a");
    }
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary.as_array().unwrap().len(), 3);
}

#[test]
fn models_import_takes_an_onnx_actor_and_refuses_one_of_another_task() {
    let dir = tempfile::tempdir().unwrap();
    let fixture = dir.path().join("fixture");
    let out = hcswarm(&[
        "models",
        "fixture",
        "--out",
        fixture.to_str().unwrap(),
        "--task",
        "rendezvous",
        "--no-consensus",
    ]);
    assert_success(&out);
    let actor = fixture.join("actor.onnx");
    let imported = dir.path().join("imported");
    let out = hcswarm(&[
        "models",
        "import",
        actor.to_str().unwrap(),
        "--task",
        "rendezvous",
        "--name",
        "from-onnx",
        "--out",
        imported.to_str().unwrap(),
        "--agents",
        "3",
    ]);
    assert_success(&out);
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(imported.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["name"], "from-onnx");
    assert_eq!(manifest["algorithm"], "mappo");
    assert_eq!(manifest["hyperparameters"]["agents"], 3);
    assert_eq!(
        manifest["files"]["actor.onnx"],
        hcswarm_sha256(&std::fs::read(&actor).unwrap())
    );
    // The same actor for Navigation: its observation is another size, refused with the
    // size the task needs, and nothing written.
    let refused = dir.path().join("refused");
    let out = hcswarm(&[
        "models",
        "import",
        actor.to_str().unwrap(),
        "--task",
        "navigation",
        "--name",
        "x",
        "--out",
        refused.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("the task needs"), "{}", stderr(&out));
    assert!(!refused.join("manifest.json").exists());
}

/// The SHA-256 of `bytes` as a manifest records it, by the `sha256sum` tool.
fn hcswarm_sha256(bytes: &[u8]) -> String {
    use std::io::Write;
    let mut child = std::process::Command::new("sha256sum")
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(bytes).unwrap();
    let out = child.wait_with_output().unwrap();
    String::from_utf8(out.stdout)
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap()
        .to_owned()
}

#[test]
fn models_client_drives_a_real_policy_server() {
    let dir = std::env::temp_dir().join(format!("hcswarm-models-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let v1 = dir.join("v1");
    let v2 = dir.join("v2");
    for (path, version) in [(&v1, "1"), (&v2, "2")] {
        let out = hcswarm(&[
            "models",
            "fixture",
            "--out",
            path.to_str().unwrap(),
            "--name",
            "fx",
            "--bundle-version",
            version,
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    // Both on ports the operating system picks; the server prints its admin address once
    // the API listens, so the first call finds it up.
    let mut server = Proc::hcswarm(&[
        "policy-server",
        "--bundle",
        v1.to_str().unwrap(),
        "--admin",
        "127.0.0.1:0",
        "--token",
        "tok",
        "--swarm",
        "cli",
        "--listen",
        "tcp/127.0.0.1:0",
        "--repository",
        dir.join("repo").to_str().unwrap(),
    ]);
    let admin = server.word_after("admin API on http://", 30);
    let server_url = format!("http://{admin}");
    let out = hcswarm(&["models", "list", "--server", &server_url]);
    assert_success(&out);
    let list: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(list[0]["version"], "1");
    assert_eq!(list[0]["active"], true);
    let push_v2 = |token: &str| {
        let args = [
            "models",
            "push",
            v2.to_str().unwrap(),
            "--activate",
            "--server",
            &server_url,
            "--token",
            token,
        ];
        hcswarm(&args)
    };
    let out = push_v2("nope");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("401") && err.contains("wrong bearer token"),
        "{err}"
    );
    let out = push_v2("tok");
    assert_success(&out);
    let body: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(body["active"]["version"], "2");
    let out = hcswarm(&[
        "models",
        "rollback",
        "--server",
        &server_url,
        "--token",
        "tok",
    ]);
    assert!(out.status.success());
    let out = hcswarm(&[
        "models",
        "delete",
        "fx",
        "1",
        "--server",
        &server_url,
        "--token",
        "tok",
    ]);
    assert!(!out.status.success(), "the active bundle cannot be deleted");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("is active"), "{err}");
    drop(server);
    std::fs::remove_dir_all(dir).ok();
}

fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn train_refuses_bad_configs_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("run");
    let out = out_dir.to_str().unwrap();
    let bad_task = hcswarm(&["train", "--task", "soccer", "--out", out]);
    assert!(!bad_task.status.success());
    assert!(
        stderr(&bad_task).contains("soccer"),
        "{}",
        stderr(&bad_task)
    );

    let heads = dir.path().join("heads.toml");
    std::fs::write(&heads, "algo = \"hcmarl\"\n[consensus]\nheads = 3\n").unwrap();
    let hcmarl = hcswarm(&["train", "--config", heads.to_str().unwrap(), "--out", out]);
    assert!(!hcmarl.status.success());
    assert!(
        stderr(&hcmarl).contains("consensus.heads (3) must divide consensus.size (16)"),
        "{}",
        stderr(&hcmarl)
    );

    let config = dir.path().join("bad.toml");
    std::fs::write(&config, "gamma = 1.5\n").unwrap();
    let bad_value = hcswarm(&["train", "--config", config.to_str().unwrap(), "--out", out]);
    assert!(!bad_value.status.success());
    assert!(
        stderr(&bad_value).contains("gamma must be in [0, 1]"),
        "{}",
        stderr(&bad_value)
    );

    std::fs::write(&config, "learning_rate = 0.1\n").unwrap();
    let unknown = hcswarm(&["train", "--config", config.to_str().unwrap(), "--out", out]);
    assert!(!unknown.status.success());
    assert!(
        stderr(&unknown).contains("learning_rate"),
        "{}",
        stderr(&unknown)
    );
    assert!(!out_dir.exists(), "nothing written for a refused run");
}

#[test]
fn train_export_eval_and_plot_as_a_user_runs_them() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("small.toml");
    std::fs::write(
        &config,
        "envs = 8\nrollout = 16\nepochs = 1\neval_episodes = 2\n",
    )
    .unwrap();
    let run = dir.path().join("run");
    let run_s = run.to_str().unwrap();
    let printed = hcswarm(&[
        "train",
        "--config",
        config.to_str().unwrap(),
        "--print-config",
    ]);
    assert_success(&printed);
    assert!(String::from_utf8_lossy(&printed.stdout).contains("rollout = 16"));

    let train = hcswarm(&[
        "train",
        "--config",
        config.to_str().unwrap(),
        "--task",
        "navigation",
        "--steps",
        "256",
        "--seed",
        "4",
        "--out",
        run_s,
    ]);
    assert_success(&train);
    for file in [
        "config.toml",
        "metrics.csv",
        "checkpoint.mpk",
        "eval.json",
        "learning_curve.svg",
    ] {
        assert!(run.join(file).exists(), "{file} missing");
    }
    let recorded = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(
        recorded.contains("task = \"navigation\"") && recorded.contains("seed = 4"),
        "{recorded}"
    );

    // The exported bundle, run by the policy server's engine, and the checkpoint, run by burn,
    // act the same: same episodes, same figures.
    let eval_json = |path: &str| {
        let out = hcswarm(&["eval", path, "--episodes", "2", "--agents", "3", "--json"]);
        assert_success(&out);
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let v = &v[0];
        (
            v["steps_mean"].as_f64().unwrap(),
            v["collisions_mean"].as_f64().unwrap(),
            v["task"].clone(),
        )
    };
    let bundle = run.join("bundle");
    let (bundle_steps, bundle_collisions, task) = eval_json(bundle.to_str().unwrap());
    let (ckpt_steps, ckpt_collisions, _) = eval_json(run_s);
    assert_eq!(task, "navigation");
    assert_eq!(
        (bundle_steps, bundle_collisions),
        (ckpt_steps, ckpt_collisions)
    );

    let exported = dir.path().join("nav/9");
    let export = hcswarm(&[
        "export",
        run_s,
        "--out",
        exported.to_str().unwrap(),
        "--name",
        "nav",
        "--bundle-version",
        "9",
    ]);
    assert_success(&export);
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(exported.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(
        (manifest["name"].as_str(), manifest["version"].as_str()),
        (Some("nav"), Some("9"))
    );

    let svg = dir.path().join("curves.svg");
    let plot = hcswarm(&[
        "plot",
        run_s,
        run_s,
        "--metric",
        "step_reward",
        "--out",
        svg.to_str().unwrap(),
    ]);
    assert_success(&plot);
    assert!(
        std::fs::read_to_string(&svg)
            .unwrap()
            .contains("mappo navigation N=3 (2 seeds)")
    );

    let again = hcswarm(&[
        "train",
        "--config",
        config.to_str().unwrap(),
        "--steps",
        "256",
        "--out",
        run_s,
    ]);
    assert!(!again.status.success());
    assert!(stderr(&again).contains("--resume"), "{}", stderr(&again));
    // --resume without --config goes on from the run's own config (navigation, 8 envs).
    let resumed = hcswarm(&["train", "--steps", "512", "--resume", "--out", run_s]);
    assert_success(&resumed);
    let csv = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    assert_eq!(
        csv.lines().count(),
        1 + 4,
        "two more updates of 8 x 16 env-steps"
    );
}

/// A configs directory (as train/configs/ is) whose Rendezvous runs train in updates of
/// 8 x 16 env-steps and evaluate on 2 episodes.
fn tiny_rendezvous_configs(dir: &std::path::Path) -> std::path::PathBuf {
    let configs = dir.join("configs");
    std::fs::create_dir(&configs).unwrap();
    std::fs::write(
        configs.join("rendezvous.toml"),
        "envs = 8\nrollout = 16\nepochs = 1\neval_episodes = 2\n",
    )
    .unwrap();
    configs
}

/// `hcswarm experiment SETTING --seeds SEEDS --algos mappo` with its runs, archive and configs
/// directories, and `extra` flags.
fn mappo_experiment(
    setting: &str,
    seeds: &str,
    [runs, archive, configs]: [&std::path::Path; 3],
    extra: &[&str],
) -> std::process::Output {
    let mut args = vec![
        "experiment",
        setting,
        "--seeds",
        seeds,
        "--algos",
        "mappo",
        "--runs",
        runs.to_str().unwrap(),
        "--archive",
        archive.to_str().unwrap(),
        "--configs",
        configs.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    hcswarm(&args)
}

#[test]
fn experiment_parks_an_interrupted_run_and_resumes_it_from_the_archive() {
    let dir = tempfile::tempdir().unwrap();
    let configs = tiny_rendezvous_configs(dir.path());
    let runs = dir.path().join("runs");
    let archive = dir.path().join("results/runs");
    let experiment = |setting: &str, archive: &std::path::Path, extra: &[&str]| {
        let out = mappo_experiment(setting, "1", [&runs, archive, &configs], extra);
        assert_success(&out);
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    // A run of 256 env-steps stopped after its first update of 128: trained with the same
    // config to 128 (archived elsewhere), its evaluation removed.
    experiment("rendezvous:2:128", &dir.path().join("elsewhere"), &[]);
    let run = runs.join("rendezvous-2/mappo-s1");
    std::fs::remove_file(run.join("eval.json")).unwrap();
    let parked = experiment("rendezvous:2:256", &archive, &["--park"]);
    assert!(
        parked.contains("parked rendezvous-2/mappo-s1 (128 of 256 env-steps)"),
        "{parked}"
    );
    let parked_dir = archive.join("rendezvous-2/mappo-s1/parked");
    assert_eq!(
        std::fs::read(parked_dir.join("checkpoint.mpk")).unwrap(),
        std::fs::read(run.join("checkpoint.mpk")).unwrap()
    );
    // On a machine without the runs, the archive alone resumes it.
    std::fs::remove_dir_all(&runs).unwrap();
    let plan = experiment("rendezvous:2:256", &archive, &["--dry-run"]);
    assert!(
        plan.contains("resume from its parked checkpoint (128 of 256 env-steps done)"),
        "{plan}"
    );
    let resumed = experiment("rendezvous:2:256", &archive, &[]);
    assert!(
        resumed.contains("resuming the archive's parked checkpoint")
            && resumed.contains("archived 1 run(s)"),
        "{resumed}"
    );
    let done = archive.join("rendezvous-2/mappo-s1");
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(done.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["env_steps"], 256);
    let metrics = std::fs::read_to_string(done.join("metrics.csv")).unwrap();
    let updates: Vec<&str> = metrics
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap())
        .collect();
    assert_eq!(
        updates,
        ["1", "2"],
        "the parked update, then the one resumed"
    );
    assert!(!parked_dir.exists(), "an archived run is unparked");
}

#[test]
fn experiment_trains_what_is_missing_then_archives_and_tabulates() {
    let dir = tempfile::tempdir().unwrap();
    let configs = tiny_rendezvous_configs(dir.path());
    let runs = dir.path().join("runs");
    let archive = dir.path().join("results/runs");
    let run_experiment = |seeds: &str, extra: &[&str]| {
        mappo_experiment(
            "rendezvous:2:256",
            seeds,
            [&runs, &archive, &configs],
            extra,
        )
    };
    let experiment = |extra: &[&str]| {
        let out = run_experiment("1,2", extra);
        assert_success(&out);
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let first = experiment(&["--keep-bundles", "mappo-s1"]);
    assert!(first.contains("archived 2 run(s)"), "{first}");
    // The named run's bundle is archived as the run exported it; the other's is not.
    let bundle = runs.join("rendezvous-2/mappo-s1/bundle");
    let kept = archive.join("rendezvous-2/mappo-s1/bundle");
    for file in ["manifest.json", "actor.onnx"] {
        assert_eq!(
            std::fs::read(kept.join(file)).unwrap(),
            std::fs::read(bundle.join(file)).unwrap(),
            "{file}"
        );
    }
    assert!(!archive.join("rendezvous-2/mappo-s2/bundle").exists());
    for seed in [1, 2] {
        let run = archive.join(format!("rendezvous-2/mappo-s{seed}"));
        let summary: serde_json::Value =
            serde_json::from_slice(&std::fs::read(run.join("summary.json")).unwrap()).unwrap();
        assert_eq!(summary["env_steps"], 256, "two updates of 8 x 16 env-steps");
        assert!(summary["steps_safe"].as_f64().unwrap() > 0.0);
        let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
        assert!(
            config.contains("envs = 8") && config.contains(&format!("seed = {seed}")),
            "{config}"
        );
        let metrics = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
        assert_eq!(metrics.lines().count(), 1 + 2, "{metrics}");
    }
    let results = dir.path().join("results");
    let table = std::fs::read_to_string(results.join("results.md")).unwrap();
    assert!(
        table.contains("| rendezvous-2 | mappo | 2 | 256 | "),
        "{table}"
    );
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(results.join("results.json")).unwrap()).unwrap();
    assert_eq!(
        json["rendezvous-2/mappo"]["env_steps"],
        serde_json::json!([256, 256])
    );
    let curves = std::fs::read_to_string(results.join("rendezvous-2-learning_curves.svg")).unwrap();
    assert!(curves.contains("mappo rendezvous N=2 (2 seeds)"));

    // Called again it trains nothing: finished runs are skipped, archived ones kept.
    let checkpoint = runs.join("rendezvous-2/mappo-s1/checkpoint.mpk");
    let written = std::fs::metadata(&checkpoint).unwrap().modified().unwrap();
    let again = experiment(&[]);
    assert!(again.contains("archived 0 run(s)"), "{again}");
    assert_eq!(
        std::fs::metadata(&checkpoint).unwrap().modified().unwrap(),
        written
    );
    // The archive alone rebuilds the same table once the runs are gone.
    std::fs::remove_dir_all(&runs).unwrap();
    std::fs::remove_file(results.join("results.md")).unwrap();
    experiment(&["--no-train"]);
    assert_eq!(
        std::fs::read_to_string(results.join("results.md")).unwrap(),
        table
    );
    assert!(
        !runs.join("rendezvous-2").exists(),
        "--no-train trains nothing"
    );
    // The kept bundle outlives the runs and still runs.
    assert_success(&hcswarm(&[
        "eval",
        kept.to_str().unwrap(),
        "--episodes",
        "1",
    ]));

    // A dry run says what each run would do and touches nothing.
    let dry_run = |seeds: &str| {
        let out = run_experiment(seeds, &["--dry-run"]);
        assert_success(&out);
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let plan = dry_run("1,2,3");
    for line in [
        "rendezvous-2/mappo-s1        archived",
        "rendezvous-2/mappo-s3        train 256 env-steps",
        "1 run(s) to train or resume: 256 env-steps left",
    ] {
        assert!(plan.contains(line), "{line:?} in {plan}");
    }
    assert!(!runs.exists(), "a dry run trains nothing");

    // A run another process trains is left to it, in a dry run as in a real one.
    let busy = runs.join("rendezvous-2/mappo-s3");
    std::fs::create_dir_all(&busy).unwrap();
    let lock = hcswarm_train::run::lock_run(&busy).unwrap();
    let plan = dry_run("3");
    assert!(
        plan.contains("rendezvous-2/mappo-s3        another process is training it"),
        "{plan}"
    );
    let skipped = run_experiment("3", &[]);
    assert_success(&skipped);
    assert!(
        String::from_utf8_lossy(&skipped.stdout)
            .contains("another process is training it; skipped")
    );
    assert!(
        !busy.join("config.toml").exists(),
        "its files are left alone"
    );
    drop(lock);
    std::fs::remove_dir_all(&runs).unwrap();

    // A run that cannot train is named and fails the command; the table is still rebuilt.
    let broken = runs.join("rendezvous-2/mappo-s3");
    std::fs::create_dir_all(&broken).unwrap();
    std::fs::write(broken.join("checkpoint.mpk"), b"not a checkpoint").unwrap();
    assert!(
        dry_run("3").contains("resume from its checkpoint (0 of 256 env-steps done)"),
        "{}",
        dry_run("3")
    );
    let failing = run_experiment("3", &[]);
    assert!(!failing.status.success());
    assert!(
        stderr(&failing).contains("1 run(s) failed: rendezvous-2/mappo-s3"),
        "{}",
        stderr(&failing)
    );
    assert_eq!(
        std::fs::read_to_string(results.join("results.md")).unwrap(),
        table
    );

    let bad = hcswarm(&["experiment", "rendezvous:3"]);
    assert!(!bad.status.success());
    assert!(
        stderr(&bad).contains("TASK:ROBOTS:ENV_STEPS"),
        "{}",
        stderr(&bad)
    );
}

#[test]
fn happo_and_hcmarl_bundles_evaluate_as_their_checkpoints() {
    // `hcswarm eval` of the bundle runs the policy server's engine (tract; one actor per agent
    // index for HAPPO, the consensus with the server's history rule for HC-MARL); of the run
    // directory, the trainer's own networks (burn). Same episodes, same figures.
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("small.toml");
    std::fs::write(
        &config,
        "envs = 8\nrollout = 16\nepochs = 1\neval_episodes = 2\n",
    )
    .unwrap();
    for algo in ["happo", "hcmarl"] {
        let run = dir.path().join(algo);
        let run_s = run.to_str().unwrap();
        let train = hcswarm(&[
            "train",
            "--config",
            config.to_str().unwrap(),
            "--algo",
            algo,
            "--task",
            "navigation",
            "--steps",
            "384",
            "--out",
            run_s,
        ]);
        assert_success(&train);
        let eval = |path: &str| {
            let out = hcswarm(&["eval", path, "--episodes", "2", "--json"]);
            assert_success(&out);
            let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
            (
                v[0]["steps_mean"].as_f64().unwrap(),
                v[0]["collisions_mean"].as_f64().unwrap(),
                v[0]["return_mean"].as_f64().unwrap(),
            )
        };
        let bundle = eval(run.join("bundle").to_str().unwrap());
        let checkpoint = eval(run_s);
        assert_eq!(bundle.0, checkpoint.0, "{algo}: steps");
        assert_eq!(bundle.1, checkpoint.1, "{algo}: collisions");
        assert!(
            (bundle.2 - checkpoint.2).abs() < 1e-3,
            "{algo}: return {} vs {}",
            bundle.2,
            checkpoint.2
        );
    }
}

#[test]
fn bundled_models_load_and_solve_their_task() {
    let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models");
    let mut checked = 0;
    let bundles = std::fs::read_dir(&models)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_dir())
        .flat_map(|name| std::fs::read_dir(name).unwrap().map(|e| e.unwrap().path()));
    for version in bundles {
        let out = hcswarm(&[
            "eval",
            version.to_str().unwrap(),
            "--episodes",
            "10",
            "--safety",
            "--json",
        ]);
        assert_success(&out);
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        for way in v.as_array().unwrap() {
            let success = way["success_rate"].as_f64().unwrap();
            // Predator-Prey's bundles catch the prey in about 90 % of episodes, the local
            // baseline in two thirds (models/README.md); an untrained policy catches it in none.
            let floor = if way["task"] == "predator-prey" {
                0.6
            } else {
                0.8
            };
            assert!(success >= floor, "{}: {way}", version.display());
        }
        checked += 1;
    }
    assert!(checked >= 2, "the trained bundles are in models/");
}

#[test]
fn an_experiment_spec_runs_its_arms_stage_by_stage() {
    let dir = tempfile::tempdir().unwrap();
    let configs = tiny_rendezvous_configs(dir.path());
    let runs = dir.path().join("runs");
    let archive = dir.path().join("results/runs");
    let spec = dir.path().join("spec.toml");
    let write_spec = |extra: &str| {
        std::fs::write(
            &spec,
            format!(
                r#"runs = "{}"
archive = "{}"
configs = "{}"

[arms.mappo]
algo = "mappo"

[arms.hcmarl-k1]
algo = "hcmarl"
set = {{ consensus = {{ classes = 1, hidden = 8 }} }}
{extra}
[[stage]]
name = "first"
settings = ["rendezvous:2:256"]
arms = ["hcmarl-k1", "mappo"]
seeds = [1]

[[stage]]
name = "second"
settings = ["rendezvous:2:256"]
arms = ["mappo"]
seeds = [1, 2]
"#,
                runs.display(),
                archive.display(),
                configs.display()
            ),
        )
        .unwrap();
    };
    write_spec("");
    let spec_arg = spec.to_str().unwrap();
    let out = hcswarm(&["experiment", "--spec", spec_arg, "--dry-run"]);
    assert_success(&out);
    let plan = String::from_utf8_lossy(&out.stdout).into_owned();
    // In stage order, a run two stages name listed once.
    let listed: Vec<&str> = plan
        .lines()
        .filter(|l| l.starts_with("rendezvous-2/"))
        .map(|l| l.split_whitespace().next().unwrap())
        .collect();
    assert_eq!(
        listed,
        [
            "rendezvous-2/hcmarl-k1-s1",
            "rendezvous-2/mappo-s1",
            "rendezvous-2/mappo-s2"
        ],
        "{plan}"
    );
    assert!(
        plan.contains("3 run(s) to train or resume: 768 env-steps left"),
        "{plan}"
    );
    assert!(!runs.exists(), "a dry run trains nothing");

    let out = hcswarm(&["experiment", "--spec", spec_arg]);
    assert_success(&out);
    // The arm's changes are in the archived run's config, over the task's base config.
    let config =
        std::fs::read_to_string(archive.join("rendezvous-2/hcmarl-k1-s1/config.toml")).unwrap();
    let config: toml::Table = toml::from_str(&config).unwrap();
    assert_eq!(config["algo"].as_str(), Some("hcmarl"));
    assert_eq!(config["envs"].as_integer(), Some(8));
    assert_eq!(config["consensus"]["classes"].as_integer(), Some(1));
    assert_eq!(config["consensus"]["hidden"].as_integer(), Some(8));
    let table = std::fs::read_to_string(dir.path().join("results/results.md")).unwrap();
    assert!(
        table.contains("| rendezvous-2 | hcmarl-k1 | 1 |"),
        "{table}"
    );
    assert!(table.contains("| rendezvous-2 | mappo | 2 |"), "{table}");
    // Now everything is archived, and the plan estimates from what was measured.
    let out = hcswarm(&["experiment", "--spec", spec_arg, "--dry-run"]);
    let plan = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(plan.contains("0 run(s) to train or resume"), "{plan}");

    // A stage naming an arm that is not defined, or an arm whose changes do not parse, is
    // refused before anything runs.
    write_spec(
        "[[stage]]\nname = \"x\"\nsettings = [\"rendezvous:2:256\"]\narms = [\"nope\"]\nseeds = [1]\n",
    );
    let out = hcswarm(&["experiment", "--spec", spec_arg, "--dry-run"]);
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("names arm \"nope\""),
        "{}",
        stderr(&out)
    );
    write_spec("[arms.bad]\nalgo = \"hcmarl\"\nset = { consensus = { clases = 2 } }\n");
    let out = hcswarm(&["experiment", "--spec", spec_arg, "--dry-run"]);
    assert!(!out.status.success());
    assert!(stderr(&out).contains("arm bad"), "{}", stderr(&out));
}

/// Two policy servers with failover serve a real-time swarm (simulator node, three robots'
/// runtimes, every part a process of its own); the serving one is killed with SIGKILL
/// mid-episode: the standby takes over, no robot stops for a tick, the episode completes
/// without a collision, and the killed server, started again, stands by.
#[test]
fn a_killed_policy_server_fails_over_and_no_robot_stops() {
    kill_the_serving_policy_server(None);
}

/// The same under the swarm's lockdown (mutual TLS, the ACL of `hcswarm zenoh-pki`, each
/// process its own certificate): the ACL lets the servers' failover tokens through.
#[test]
fn a_killed_policy_server_fails_over_under_the_swarms_acl() {
    let pki = tempfile::tempdir().unwrap();
    let dir = pki.path().to_str().unwrap();
    let out = hcswarm(&["zenoh-pki", "--out", dir, "--swarm", "fo", "--agents", "3"]);
    assert!(out.status.success(), "{}", stderr(&out));
    kill_the_serving_policy_server(Some(pki.path()));
}

fn kill_the_serving_policy_server(pki: Option<&std::path::Path>) {
    let _turn = wall_clock_turn();
    let scheme = if pki.is_some() { "tls" } else { "tcp" };
    let any_port = format!("{scheme}/127.0.0.1:0");
    let bundle = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../models/mappo-navigation-3/3"
    );
    let (repo_a, repo_b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    // Every process's common flags, its identity's under the lockdown.
    let common = |identity: &str| -> Vec<String> {
        let mut args: Vec<String> = [
            "--swarm",
            "fo",
            "--log",
            "warn,hcswarm=info,hcswarm_policy_server=info",
        ]
        .map(String::from)
        .into();
        if let Some(pki) = pki {
            let dir = pki.to_str().unwrap().to_owned();
            let acl = pki.join("acl.json5").to_str().unwrap().to_owned();
            args.extend([
                "--zenoh-tls-dir".into(),
                dir,
                "--zenoh-identity".into(),
                identity.into(),
                "--zenoh-acl".into(),
                acl,
            ]);
        }
        args
    };
    let spawn =
        |args: Vec<String>| Proc::hcswarm(&args.iter().map(String::as_str).collect::<Vec<_>>());
    // The node is the hub, on a port the operating system picks; it says which.
    let mut node = spawn(
        [
            "sim-node",
            "--real-time",
            "--seed",
            "1",
            "--listen",
            &any_port,
        ]
        .map(String::from)
        .into_iter()
        .chain(common("sim-node"))
        .collect(),
    );
    let hub = node.zenoh_endpoint(scheme, 30);
    let peer = ["--listen", any_port.as_str(), "--connect", hub.as_str()].map(String::from);
    let server = |name: &str, repo: &tempfile::TempDir| {
        let repo = repo.path().to_str().unwrap();
        spawn(
            ["policy-server", "--bundle", bundle, "--token", "t"]
                .into_iter()
                .chain(["--admin", "127.0.0.1:0", "--repository", repo])
                .chain(["--failover", name])
                .map(String::from)
                .chain(common("policy-server"))
                .chain(peer.clone())
                .collect(),
        )
    };
    let mut primary = server("a", &repo_a);
    primary.wait_for("serving mappo-navigation-3/3", 60);
    let mut standby = server("b", &repo_b);
    standby.wait_for("standing by with mappo-navigation-3/3", 60);
    // One process for the three robots; under the lockdown one per robot, each with its own
    // certificate (the ACL names the robot a session may publish for).
    let robot_sets: Vec<&str> = if pki.is_some() {
        vec!["robot-0", "robot-1", "robot-2"]
    } else {
        vec!["robot-0..2"]
    };
    let runtimes: Vec<Proc> = robot_sets
        .iter()
        .map(|robots| {
            spawn(
                ["runtime", "--robots", robots, "--agents", "3"]
                    .map(String::from)
                    .into_iter()
                    .chain(common(robots))
                    .chain(peer.clone())
                    .collect(),
            )
        })
        .collect();
    // The moment under test, mid-episode: the node has run for 5 s of its episode (the task
    // takes about 30 s). No process prints when the robots first drive, so these 5 s also
    // cover their start: had they started late, the kill came earlier in their episode,
    // which the checks below cannot tell apart.
    std::thread::sleep(std::time::Duration::from_secs(5));
    assert!(primary.signal("-KILL"));
    standby.wait_for("taking over", 10);
    let mut restarted = server("a", &repo_a);
    restarted.wait_for("standing by with", 60);
    let node_out = node.finish(120);
    let mut runtime_out = Vec::new();
    for runtime in runtimes {
        assert!(runtime.signal("-INT"));
        runtime_out.extend(runtime.finish(30));
    }
    assert!(restarted.signal("-INT"));
    assert!(standby.signal("-INT"));
    let standby_out = standby.finish(30);
    restarted.finish(30);

    let (row, cells) = first_episode(&node_out);
    assert_eq!(cells[3], "true", "completed: {row}");
    assert_eq!(cells[4], "0", "no collision: {row}");
    assert_eq!(cells[5], "0", "no late tick: {row}");
    for robot in ["robot-0", "robot-1", "robot-2"] {
        let line = runtime_out
            .iter()
            .find(|l| l.starts_with(&format!("{robot}:")))
            .unwrap_or_else(|| panic!("no report of {robot}:\n{}", runtime_out.join("\n")));
        assert!(line.contains(" 0 stopped,"), "{line}");
    }
    assert!(
        standby_out.iter().any(|l| l.contains("took over serving")),
        "{}",
        standby_out.join("\n")
    );
    println!("{row}");
}
