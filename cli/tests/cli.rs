//! The `hcswarm` binary as a user runs it.

use std::process::Command;

fn hcswarm(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_hcswarm"))
        .args(args)
        .output()
        .expect("the binary runs")
}

#[test]
fn every_subcommand_documents_its_defaults() {
    for sub in ["demo", "sim"] {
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
        "--json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["task"], "rendezvous");
    assert_eq!(report["stats"]["episodes"], 4);
    let success = report["stats"]["success_rate"].as_f64().unwrap();
    assert!(success >= 0.75, "heuristic should gather: {report}");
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
fn demo_writes_its_pictures() {
    let dir = std::env::temp_dir().join(format!("hcswarm-demo-test-{}", std::process::id()));
    let out = hcswarm(&[
        "demo",
        "--out",
        dir.to_str().unwrap(),
        "--episodes",
        "1",
        "--agents",
        "3",
        "--picture-size",
        "64",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for task in ["predator-prey", "rendezvous", "navigation"] {
        let gif = std::fs::read(dir.join(format!("{task}-3.gif"))).unwrap();
        assert_eq!(&gif[..6], b"GIF89a");
    }
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary.as_array().unwrap().len(), 3);
    std::fs::remove_dir_all(dir).ok();
}
