//! Policy-server figures: inference latency at batch 1 (p50/p99) and throughput at batch
//! 100 for consensus + actor and actor alone; the Zenoh observation-to-action round trip at
//! 10 and 100 Hz; and the swap time from upload to active.
//!
//! Run with: `cargo bench -p hcswarm-policy-server --bench serving`

use hcswarm_bundle::fixtures::{FixtureSpec, write_fixture_bundle};
use hcswarm_bundle::read_bundle;
use hcswarm_core::{
    ActionMsg, OBSERVATION_LAYOUT_VERSION, ObservationMsg, Task, WIRE_VERSION, WireMessage,
    observation_size,
};
use hcswarm_policy_server::{
    BatchInput, Engine, PolicyServer, ServerConfig, ZenohEndpoints, free_loopback_port,
    zenoh_config,
};
use std::time::{Duration, Instant};

fn percentile(sorted: &[Duration], q: f64) -> f64 {
    let i = ((sorted.len() as f64 - 1.0) * q).round() as usize;
    sorted[i].as_secs_f64() * 1e6
}

fn engine_figures(dir: &std::path::Path) {
    println!("| bundle | batch 1 p50 (us) | batch 1 p99 (us) | batch 100 (obs/s) |");
    println!("|---|---|---|---|");
    for (label, spec) in [
        (
            "consensus + actor",
            FixtureSpec::hcmarl("bench", "1", Task::Rendezvous, 1),
        ),
        (
            "actor only",
            FixtureSpec::mappo("bench", "2", Task::Rendezvous, 1),
        ),
    ] {
        let path = dir.join(format!("engine-{}", spec.version));
        write_fixture_bundle(&path, &spec).unwrap();
        let bundle = read_bundle(&path).unwrap();
        let engine = Engine::load(&bundle, None).unwrap();
        let d = bundle.manifest.observation.size;
        let h = bundle.manifest.history;
        let obs: Vec<f32> = (0..d).map(|i| (i as f32 * 0.37).sin()).collect();
        let history: Vec<f32> = (0..h).flat_map(|_| obs.iter().copied()).collect();
        let single = BatchInput {
            obs: &obs,
            history: &history,
            batch: 1,
        };
        for _ in 0..200 {
            engine.infer(0, &single).unwrap();
        }
        let mut times = Vec::with_capacity(5000);
        for _ in 0..5000 {
            let t = Instant::now();
            std::hint::black_box(engine.infer(0, &single).unwrap());
            times.push(t.elapsed());
        }
        times.sort();
        let obs100: Vec<f32> = (0..100).flat_map(|_| obs.iter().copied()).collect();
        let hist100: Vec<f32> = (0..100).flat_map(|_| history.iter().copied()).collect();
        let batch = BatchInput {
            obs: &obs100,
            history: &hist100,
            batch: 100,
        };
        engine.infer(0, &batch).unwrap();
        let start = Instant::now();
        let mut n = 0;
        while start.elapsed() < Duration::from_secs(2) {
            std::hint::black_box(engine.infer(0, &batch).unwrap());
            n += 100;
        }
        println!(
            "| {label} | {:.1} | {:.1} | {:.3e} |",
            percentile(&times, 0.5),
            percentile(&times, 0.99),
            n as f64 / start.elapsed().as_secs_f64()
        );
    }
}

async fn zenoh_figures(dir: &std::path::Path) {
    let bundle_dir = dir.join("served");
    write_fixture_bundle(
        &bundle_dir,
        &FixtureSpec::hcmarl("served", "1", Task::Rendezvous, 3),
    )
    .unwrap();
    let port = free_loopback_port().unwrap();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut config = ServerConfig::new("bench", dir.join("repo"), "t");
    config.initial_bundle = Some(bundle_dir);
    config.admin_addr = "127.0.0.1:0".parse().unwrap();
    config.zenoh = ZenohEndpoints {
        listen: vec![endpoint.clone()],
        connect: vec![],
        low_latency: false,
    };
    let server = PolicyServer::start(config).await.unwrap();
    let client = zenoh::open(
        zenoh_config(&ZenohEndpoints {
            listen: vec![],
            connect: vec![endpoint],
            low_latency: false,
        })
        .unwrap(),
    )
    .await
    .unwrap();
    let actions = client
        .declare_subscriber("hcswarm/bench/robot/r/action")
        .await
        .unwrap();
    let d = observation_size(Task::Rendezvous);
    let obs = |seq: u64| ObservationMsg {
        wire: WIRE_VERSION,
        robot: "r".into(),
        episode: 0,
        seq,
        stamp_ns: 0,
        task: Task::Rendezvous,
        layout: OBSERVATION_LAYOUT_VERSION,
        obs: (0..d)
            .map(|i| ((i as u64 + seq) % 7) as f32 / 7.0)
            .collect(),
    };
    // Wait for the link.
    let mut seq = 0;
    loop {
        client
            .put("hcswarm/bench/robot/r/obs", obs(seq).to_bytes())
            .await
            .unwrap();
        seq += 1;
        if tokio::time::timeout(Duration::from_millis(100), actions.recv_async())
            .await
            .is_ok()
        {
            break;
        }
    }
    println!("| rate | samples | round trip p50 (us) | p99 (us) |");
    println!("|---|---|---|---|");
    for (hz, samples) in [(10u64, 50usize), (100, 300)] {
        let period = Duration::from_micros(1_000_000 / hz);
        let mut times = Vec::with_capacity(samples);
        let mut tick = tokio::time::interval(period);
        for _ in 0..samples {
            tick.tick().await;
            seq += 1;
            let t = Instant::now();
            client
                .put("hcswarm/bench/robot/r/obs", obs(seq).to_bytes())
                .await
                .unwrap();
            loop {
                let sample = actions.recv_async().await.unwrap();
                let a = ActionMsg::from_bytes(&sample.payload().to_bytes()).unwrap();
                if a.seq == seq {
                    break;
                }
            }
            times.push(t.elapsed());
        }
        times.sort();
        println!(
            "| {hz} Hz | {samples} | {:.1} | {:.1} |",
            percentile(&times, 0.5),
            percentile(&times, 0.99)
        );
    }

    // Swap: upload and activate a new version over HTTP.
    let next = dir.join("next");
    write_fixture_bundle(
        &next,
        &FixtureSpec::hcmarl("served", "2", Task::Rendezvous, 4),
    )
    .unwrap();
    let bundle = read_bundle(&next).unwrap();
    let mut form = reqwest::multipart::Form::new().part(
        "manifest.json",
        reqwest::multipart::Part::bytes(std::fs::read(next.join("manifest.json")).unwrap())
            .file_name("manifest.json"),
    );
    for (name, bytes) in bundle.files {
        form = form.part(
            name.clone(),
            reqwest::multipart::Part::bytes(bytes).file_name(name),
        );
    }
    let t = Instant::now();
    let resp = reqwest::Client::new()
        .post(format!(
            "http://{}/v2/repository/models/served/versions/2?activate=true",
            server.admin_addr
        ))
        .bearer_auth("t")
        .multipart(form)
        .send()
        .await
        .unwrap();
    assert!(resp.status().is_success());
    println!(
        "swap (upload, validate, store, activate): {:.1} ms",
        t.elapsed().as_secs_f64() * 1e3
    );
    server.shutdown().await;
}

fn main() {
    let dir = tempfile::tempdir().unwrap();
    engine_figures(dir.path());
    tokio::runtime::Runtime::new()
        .unwrap()
        .block_on(zenoh_figures(dir.path()));
}
