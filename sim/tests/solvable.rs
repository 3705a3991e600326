//! The tasks are solvable and non-trivial: the scripted heuristic completes each task at
//! 3, 5 and 10 robots in most episodes, and a random policy does not.

use hcswarm_core::Task;
use hcswarm_sim::{Env, HeuristicPolicy, RandomPolicy, TaskConfig, TeamPolicy, run_episode};

const EPISODES: u64 = 20;

fn success_rate(task: Task, n: usize, policy: &mut dyn TeamPolicy) -> (f32, f32) {
    let mut env = Env::new(TaskConfig::new(task, n), 1000 + n as u64).unwrap();
    let mut successes = 0;
    let mut steps = 0;
    for _ in 0..EPISODES {
        let info = run_episode(&mut env, policy, None);
        successes += info.success as u32;
        steps += info.steps;
    }
    (
        successes as f32 / EPISODES as f32,
        steps as f32 / EPISODES as f32,
    )
}

#[test]
fn heuristic_completes_and_random_does_not() {
    let mut report = Vec::new();
    for task in Task::ALL {
        for n in [3, 5, 10] {
            let (heuristic, h_steps) = success_rate(task, n, &mut HeuristicPolicy::new());
            let (random, r_steps) = success_rate(task, n, &mut RandomPolicy::new(n as u64));
            report.push(format!(
                "{task} N={n}: heuristic {:.0}% ({h_steps:.0} steps), random {:.0}% ({r_steps:.0} steps)",
                100.0 * heuristic,
                100.0 * random
            ));
            println!("{}", report.last().unwrap());
        }
    }
    for line in &report {
        let (h, r) = parse(line);
        assert!(h >= 80.0, "heuristic should complete most episodes: {line}");
        assert!(r <= 20.0, "random should rarely complete: {line}");
    }
}

fn parse(line: &str) -> (f32, f32) {
    let pct = |key: &str| {
        let rest = &line[line.find(key).unwrap() + key.len()..];
        rest[..rest.find('%').unwrap()]
            .trim()
            .parse::<f32>()
            .unwrap()
    };
    (pct("heuristic"), pct("random"))
}
