//! `hcswarm experiment`: the comparisons of docs/training.md
//! ("Experiments (`hcswarm experiment`)"), a thin shell over `hcswarm_experiment`.

use super::train::{progress_reporter, train_device};
use anyhow::{Result, bail};
use clap::Args;
use hcswarm_experiment::{Arm, Setting, Spec, Stage, refresh, results_dir, train_run};
use hcswarm_train::Algorithm;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct ExperimentArgs {
    /// The whole protocol in one file (experiments/paper.toml): arms (an algorithm and its
    /// config changes, e.g. HC-MARL's controls), and stages of settings x arms x seeds run
    /// in order. Without it the flags below make one stage of plain algorithms.
    #[arg(long, conflicts_with_all = ["settings", "seeds", "algos", "keep_bundles"])]
    pub spec: Option<PathBuf>,
    /// Settings as TASK:ROBOTS:ENV_STEPS; every algorithm and seed gets the same budget.
    #[arg(default_values = [
        "rendezvous:3:2000000",
        "rendezvous:5:6000000",
        "navigation:3:20000000",
        "predator-prey:3:20000000",
    ])]
    pub settings: Vec<Setting>,
    /// Training runs' directory (checkpoints, bundles, metrics).
    #[arg(long, default_value = "runs/compare")]
    pub runs: PathBuf,
    /// Archive of finished runs; results.md, results.json and the curves go in its parent.
    #[arg(long, default_value = "docs/results/runs")]
    pub archive: PathBuf,
    /// Seeds, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1,2,3")]
    pub seeds: Vec<u64>,
    /// Algorithms, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "mappo,happo,hcmarl")]
    pub algos: Vec<Algorithm>,
    /// Per-task settings: TASK.toml there is the base config of every run on that task
    /// (the command line sets algorithm, robots, seed and steps).
    #[arg(long, default_value = "train/configs")]
    pub configs: PathBuf,
    /// Runs (ARM-sSEED, comma-separated) whose bundle the archive keeps, in every setting
    /// (ARCHIVE/SETTING/RUN/bundle), so it outlives the runs' directory. None by default.
    #[arg(long, value_delimiter = ',')]
    pub keep_bundles: Vec<String>,
    /// Train nothing: only evaluate and archive finished runs, redraw and tabulate.
    #[arg(long)]
    pub no_train: bool,
    /// Change nothing: say what each run would do (archived, to archive, to resume, to train)
    /// and how many env-steps are left.
    #[arg(long, conflicts_with = "no_train")]
    pub dry_run: bool,
    /// Train nothing: park every run that has a checkpoint but is not finished (the one
    /// another process trains now included, as last saved) in the archive
    /// (ARCHIVE/SETTING/RUN/parked: checkpoint, config, metrics), so a later call on a
    /// machine without the runs' directory resumes it from there.
    #[arg(long, conflicts_with_all = ["no_train", "dry_run"])]
    pub park: bool,
}

pub fn run(args: ExperimentArgs) -> Result<()> {
    let spec = match &args.spec {
        Some(path) => Spec::read(path)?,
        None => spec_of_flags(&args),
    };
    let mut out = std::io::stdout();
    if args.dry_run {
        println!("{}", hcswarm_experiment::plan(&spec));
        return Ok(());
    }
    if args.park {
        let parked = hcswarm_experiment::park(&spec, &mut out)?;
        println!("parked {parked} run(s) in {}", spec.archive.display());
        return Ok(());
    }
    let mut failed = Vec::new();
    let mut archived = 0;
    if !args.no_train {
        // What finished before (an earlier call stopped between training and archiving) is
        // archived before anything trains.
        archived += refresh(&spec, &mut out)?.0;
        if !spec.configs.is_dir() {
            tracing::warn!(
                "no per-task settings at {}: every run trains with the default config",
                spec.configs.display()
            );
        }
        for planned in spec.runs() {
            let updates = spec
                .config(&planned.setting, &spec.arms[&planned.arm], planned.seed)
                .map_or(0, |c| c.updates() as u64);
            let on_update = progress_reporter(updates, Some(planned.name.clone()));
            match train_run(&spec, &planned, train_device(), on_update, &mut out) {
                // Archived and tabulated at once, so a finished run survives whatever stops
                // the ones after it.
                Ok(true) => archived += refresh(&spec, &mut out)?.0,
                Ok(false) => {}
                Err(e) => {
                    eprintln!("{}: failed: {e:#}", planned.name);
                    failed.push(planned.name);
                }
            }
        }
    }
    let (now, table) = refresh(&spec, &mut out)?;
    println!(
        "archived {} run(s); {}:\n{table}",
        archived + now,
        results_dir(&spec.archive).join("results.md").display()
    );
    if !failed.is_empty() {
        bail!("{} run(s) failed: {}", failed.len(), failed.join(", "));
    }
    Ok(())
}

/// The one-stage protocol of the command-line flags.
fn spec_of_flags(args: &ExperimentArgs) -> Spec {
    Spec {
        runs: args.runs.clone(),
        archive: args.archive.clone(),
        configs: args.configs.clone(),
        arms: args
            .algos
            .iter()
            .map(|&algo| {
                (
                    algo.name().to_owned(),
                    Arm {
                        algo,
                        set: toml::Table::new(),
                    },
                )
            })
            .collect(),
        stage: vec![Stage {
            name: "comparison".into(),
            settings: args
                .settings
                .iter()
                .map(|s| format!("{}:{}:{}", s.task, s.agents, s.steps))
                .collect(),
            arms: args.algos.iter().map(|a| a.name().to_owned()).collect(),
            seeds: args.seeds.clone(),
        }],
        estimate_from: Vec::new(),
        budget_hours: None,
        bundles: args.keep_bundles.clone(),
    }
}
