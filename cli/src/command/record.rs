//! `hcswarm record` and `hcswarm replay`: a swarm's messages into an MCAP file and back.

use anyhow::{Context, Result};
use clap::Args;
use hcswarm_record::{Recorder, replay, summarize};
use hcswarm_transport::open_session;
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Args, Debug)]
pub struct RecordArgs {
    /// The MCAP file to write.
    #[arg(long, default_value = "run.mcap")]
    pub out: PathBuf,
    /// Stop after this many seconds (0: until SIGINT or SIGTERM).
    #[arg(long, default_value_t = 0)]
    pub duration_s: u64,
    #[command(flatten)]
    pub zenoh: super::ZenohArgs,
}

#[derive(Args, Debug)]
pub struct ReplayArgs {
    /// The MCAP file to replay.
    pub file: PathBuf,
    /// Print the recording's channels, message counts and time range instead.
    #[arg(long)]
    pub list: bool,
    /// Re-run the recorded simulator episodes from their recorded wheel commands instead,
    /// and check the recorded trajectory is reproduced bit for bit.
    #[arg(long, conflicts_with = "list")]
    pub verify: bool,
    /// Playback speed: 2 plays twice as fast.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    #[command(flatten)]
    pub zenoh: super::ZenohArgs,
}

pub fn run_record(args: RecordArgs) -> Result<()> {
    let session =
        open_session(&args.zenoh.endpoints()).map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let recorder = Recorder::start(&session, &args.zenoh.swarm, &args.out)?;
    println!(
        "recording swarm {:?} into {} (SIGINT to stop)",
        args.zenoh.swarm,
        args.out.display()
    );
    let stop = super::stop_on_signals();
    let started = Instant::now();
    while !stop.load(std::sync::atomic::Ordering::Relaxed)
        && (args.duration_s == 0 || started.elapsed() < Duration::from_secs(args.duration_s))
    {
        std::thread::sleep(Duration::from_millis(50));
    }
    let summary = recorder.finish().context("closing the recording")?;
    println!(
        "{}: {} messages on {} channels",
        args.out.display(),
        summary.messages,
        summary.channels.len()
    );
    Ok(())
}

pub fn run_replay(args: ReplayArgs) -> Result<()> {
    if args.list {
        let summary = summarize(&args.file)?;
        println!("| channel | messages |\n|---|---|");
        for (topic, n) in &summary.channels {
            println!("| {topic} | {n} |");
        }
        println!(
            "{} messages over {:.1} s",
            summary.messages,
            summary.end_ns.saturating_sub(summary.start_ns) as f64 * 1e-9
        );
        if !summary.derived.is_empty() {
            println!("\n| derived channel | schema | messages |\n|---|---|---|");
            for (topic, (schema, n)) in &summary.derived {
                println!("| {topic} | {schema} | {n} |");
            }
        }
        return Ok(());
    }
    if args.verify {
        let report = hcswarm_record::verify(&args.file)?;
        println!(
            "{}: {} episodes ({} ticks) re-run{}",
            args.file.display(),
            report.episodes,
            report.ticks,
            if report.skipped_episodes > 0 {
                format!(
                    ", {} joined after their start and skipped",
                    report.skipped_episodes
                )
            } else {
                String::new()
            }
        );
        if let Some(divergence) = &report.divergence {
            anyhow::bail!("the re-run diverged: {divergence}");
        }
        anyhow::ensure!(
            report.ticks > 0,
            "nothing to re-run: no complete episode start was recorded"
        );
        println!("the recorded trajectory is reproduced bit for bit");
        return Ok(());
    }
    // A missing or unreadable file is refused before joining the swarm.
    summarize(&args.file)?;
    let session =
        open_session(&args.zenoh.endpoints()).map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    // --swarm left at its default replays under the recorded swarm.
    let swarm = (args.zenoh.swarm != "default").then_some(args.zenoh.swarm.as_str());
    let published = replay(&session, &args.file, args.speed, swarm)?;
    println!("replayed {published} messages from {}", args.file.display());
    Ok(())
}
