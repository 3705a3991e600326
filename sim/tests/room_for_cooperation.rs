//! Every task leaves room for cooperation: through each robot's safety filter, a scripted
//! oracle that sees the whole state needs at least 25 % fewer steps than the best scripted
//! policy that sees only its own observation, at N = 5; both complete the task; a random
//! policy does not. (docs/results/REPORT.md, "Simulator", has the full table for N = 3, 5, 10
//! from
//! `cargo bench -p hcswarm-sim --bench room_for_cooperation`.)
//!
//! Episodes are seeded, so the figures are the same on every run.

use hcswarm_core::Task;
use hcswarm_sim::{
    Env, EpisodeStats, LocalPolicy, OraclePolicy, RandomPolicy, SafeTeam, TaskConfig, TeamPolicy,
    run_episode, safety_config,
};

const EPISODES: u64 = 30;

fn through_filter(task: Task, n: usize, policy: impl TeamPolicy) -> EpisodeStats {
    let config = TaskConfig::new(task, n);
    let mut team = SafeTeam::new(policy, safety_config(&config));
    let infos: Vec<_> = (0..EPISODES)
        .map(|seed| {
            run_episode(
                &mut Env::new(config.clone(), seed).unwrap(),
                &mut team,
                None,
            )
        })
        .collect();
    EpisodeStats::from_episodes(&infos)
}

#[test]
fn the_oracle_beats_the_local_baseline_by_a_quarter_at_five_robots() {
    for task in Task::ALL {
        let local = through_filter(task, 5, LocalPolicy::new());
        let oracle = through_filter(task, 5, OraclePolicy::new());
        println!(
            "{task} N=5: local {:.1} steps ({:.0} %), oracle {:.1} steps ({:.0} %)",
            local.steps_mean,
            100.0 * local.success_rate,
            oracle.steps_mean,
            100.0 * oracle.success_rate
        );
        assert!(
            local.success_rate >= 0.9,
            "{task}: the local baseline must solve it"
        );
        assert!(
            oracle.success_rate >= 0.95,
            "{task}: the oracle must solve it"
        );
        assert!(
            oracle.steps_mean <= 0.75 * local.steps_mean,
            "{task}: no room for cooperation: oracle {} vs local {} steps",
            oracle.steps_mean,
            local.steps_mean
        );
        assert_eq!(
            local.collisions_mean + oracle.collisions_mean,
            0.0,
            "{task}"
        );
    }
}

#[test]
fn a_random_team_does_not_complete_the_tasks() {
    for task in Task::ALL {
        let mut env = Env::new(TaskConfig::new(task, 5), 3).unwrap();
        let mut random = RandomPolicy::new(9);
        let infos: Vec<_> = (0..5)
            .map(|_| run_episode(&mut env, &mut random, None))
            .collect();
        let stats = EpisodeStats::from_episodes(&infos);
        assert!(stats.success_rate <= 0.2, "{task}: {stats:?}");
    }
}
