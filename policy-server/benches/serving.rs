//! Policy-server figures: inference latency at batch 1 (p50/p99) and throughput at batch
//! 100 for consensus + actor and actor alone; the Zenoh observation-to-action round trip at
//! 10 and 100 Hz from a client in another process (this binary again), beside a raw Zenoh
//! ping-pong between the same two processes in the same run (an echo on its own session in
//! the server's process, answering from a thread of its own as the server answers from its
//! worker); the swap time from upload to active; and a 50 Hz robot's round trip with and
//! without another robot flooding the server from its own link, in the same run.
//!
//! Run with: `cargo bench -p hcswarm-policy-server --bench serving`
//! (`HCSWARM_BENCH_SAMPLES` sets the round trips per rate, default 1000;
//! `HCSWARM_BENCH_ONLY=flood` runs the flood figures alone).

use hcswarm_bundle::fixtures::{FixtureSpec, write_fixture_bundle};
use hcswarm_bundle::read_bundle;
use hcswarm_core::{
    ActionMsg, OBSERVATION_LAYOUT_VERSION, ObservationMsg, Task, WIRE_VERSION, WireMessage,
    observation_size,
};
use hcswarm_inference::{BatchInput, Engine};
use hcswarm_policy_server::{PolicyServer, ServerConfig, ZenohEndpoints, zenoh_config};
use hcswarm_transport::loopback::ANY_LOOPBACK_PORT;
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

const CHILD_ENV: &str = "HCSWARM_SERVING_CHILD";

fn samples() -> usize {
    std::env::var("HCSWARM_BENCH_SAMPLES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1000)
}

fn observation(seq: u64) -> ObservationMsg {
    let d = observation_size(Task::Rendezvous);
    ObservationMsg {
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
    }
}

async fn zenoh_figures(dir: &std::path::Path) {
    let bundle_dir = dir.join("served");
    write_fixture_bundle(
        &bundle_dir,
        &FixtureSpec::hcmarl("served", "1", Task::Rendezvous, 3),
    )
    .unwrap();
    let mut config = ServerConfig::new("bench", dir.join("repo"), "t");
    config.initial_bundle = Some(bundle_dir);
    config.admin_addr = "127.0.0.1:0".parse().unwrap();
    config.zenoh = ZenohEndpoints::new(&[ANY_LOOPBACK_PORT.to_owned()], &[]);
    let server = PolicyServer::start(config).await.unwrap();
    let endpoint = server.zenoh_listening().remove(0);
    let echo = zenoh::open(
        zenoh_config(&ZenohEndpoints {
            listen: vec!["tcp/127.0.0.1:0".into()],
            connect: vec![endpoint.clone()],
            low_latency: false,
            mode: Default::default(),
            security: Default::default(),
        })
        .unwrap(),
    )
    .await
    .unwrap();
    let (ping_tx, pings) = std::sync::mpsc::channel::<zenoh::bytes::ZBytes>();
    let _echo_sub = echo
        .declare_subscriber("hcswarm/bench/ping")
        .callback(move |sample| {
            let _ = ping_tx.send(sample.payload().clone());
        })
        .await
        .unwrap();
    let replier = echo.clone();
    let echo_thread = std::thread::spawn(move || {
        use zenoh::Wait;
        for payload in pings {
            let _ = replier
                .put("hcswarm/bench/pong", payload)
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .express(true)
                .wait();
        }
    });
    let child_endpoint = endpoint.clone();
    let out = tokio::task::spawn_blocking(move || {
        std::process::Command::new(std::env::current_exe().unwrap())
            .env(CHILD_ENV, child_endpoint)
            .output()
    })
    .await
    .unwrap()
    .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    println!(
        "| rate | samples | raw ping-pong p50 / p99 (us) | policy round trip p50 / p99 (us) | p50 ratio | p99 ratio |"
    );
    println!("|---|---|---|---|---|---|");
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|x| x.parse().unwrap())
            .collect();
        let [hz, n, raw50, raw99, pol50, pol99] = v[..] else {
            panic!("child printed {line:?}");
        };
        println!(
            "| {hz} Hz | {n} | {raw50:.0} / {raw99:.0} | {pol50:.0} / {pol99:.0} | {:.2} | {:.2} |",
            pol50 / raw50,
            pol99 / raw99
        );
    }
    drop(_echo_sub);
    drop(echo);
    let _ = echo_thread.join();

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

/// The client process: per rate, each tick a raw ping then an observation, each waited for.
async fn client(endpoint: &str) {
    let session = zenoh::open(
        zenoh_config(&ZenohEndpoints {
            listen: vec![],
            connect: vec![endpoint.to_owned()],
            low_latency: false,
            mode: Default::default(),
            security: Default::default(),
        })
        .unwrap(),
    )
    .await
    .unwrap();
    let pongs = session
        .declare_subscriber("hcswarm/bench/pong")
        .await
        .unwrap();
    let actions = session
        .declare_subscriber("hcswarm/bench/robot/r/action")
        .await
        .unwrap();
    let ping = session
        .declare_publisher("hcswarm/bench/ping")
        .express(true)
        .await
        .unwrap();
    let obs = session
        .declare_publisher("hcswarm/bench/robot/r/obs")
        .express(true)
        .await
        .unwrap();
    // Wait until both the echo and the server answer a probe. Each answers in order, so
    // once probe `seq`'s pong and action are in, no earlier probe's answer is still coming.
    let mut seq = 0u64;
    loop {
        ping.put(seq.to_le_bytes().to_vec()).await.unwrap();
        obs.put(observation(seq).to_bytes()).await.unwrap();
        let wait = Duration::from_millis(100);
        let pong = tokio::time::timeout(wait, async {
            while let Ok(sample) = pongs.recv_async().await {
                if sample.payload().to_bytes()[..] == seq.to_le_bytes() {
                    return true;
                }
            }
            false
        });
        let pong = pong.await.unwrap_or(false);
        let action = tokio::time::timeout(wait, async {
            while let Ok(sample) = actions.recv_async().await {
                if ActionMsg::from_bytes(&sample.payload().to_bytes()).is_ok_and(|a| a.seq == seq) {
                    return true;
                }
            }
            false
        });
        let action = action.await.unwrap_or(false);
        seq += 1;
        if pong && action {
            break;
        }
    }
    while pongs.try_recv().ok().flatten().is_some() {}
    while actions.try_recv().ok().flatten().is_some() {}
    let payload_len = observation(0).to_bytes().len();
    for hz in [10u64, 100] {
        let n = samples();
        let (mut raw, mut policy) = (Vec::with_capacity(n), Vec::with_capacity(n));
        let mut tick = tokio::time::interval(Duration::from_micros(1_000_000 / hz));
        for _ in 0..n {
            tick.tick().await;
            let t = Instant::now();
            ping.put(vec![0u8; payload_len]).await.unwrap();
            pongs.recv_async().await.unwrap();
            raw.push(t.elapsed());
            seq += 1;
            let t = Instant::now();
            obs.put(observation(seq).to_bytes()).await.unwrap();
            loop {
                let sample = actions.recv_async().await.unwrap();
                let a = ActionMsg::from_bytes(&sample.payload().to_bytes()).unwrap();
                if a.seq == seq {
                    break;
                }
            }
            policy.push(t.elapsed());
        }
        raw.sort();
        policy.sort();
        println!(
            "{hz} {n} {:.1} {:.1} {:.1} {:.1}",
            percentile(&raw, 0.5),
            percentile(&raw, 0.99),
            percentile(&policy, 0.5),
            percentile(&policy, 0.99)
        );
    }
}

/// A calm robot's round trips at 50 Hz, without and then with a robot publishing
/// observations at 100x that rate from its own link.
async fn flood_figures(dir: &std::path::Path) {
    let bundle_dir = dir.join("flooded");
    write_fixture_bundle(
        &bundle_dir,
        &FixtureSpec::hcmarl("flooded", "1", Task::Rendezvous, 3),
    )
    .unwrap();
    let mut config = ServerConfig::new("flood", dir.join("flood-repo"), "t");
    config.initial_bundle = Some(bundle_dir);
    config.admin_addr = "127.0.0.1:0".parse().unwrap();
    config.zenoh = ZenohEndpoints::new(&[ANY_LOOPBACK_PORT.to_owned()], &[]);
    let server = PolicyServer::start(config).await.unwrap();
    let endpoint = server.zenoh_listening().remove(0);
    let open = || {
        zenoh::open(
            zenoh_config(&ZenohEndpoints::new(&[], std::slice::from_ref(&endpoint))).unwrap(),
        )
    };
    let calm = open().await.unwrap();
    let (tx, mut actions) = tokio::sync::mpsc::unbounded_channel();
    let _answers = calm
        .declare_subscriber("hcswarm/flood/robot/calm/action")
        .callback(move |s| {
            let _ = tx.send((
                Instant::now(),
                ActionMsg::from_bytes(&s.payload().to_bytes()).unwrap(),
            ));
        })
        .await
        .unwrap();
    // The server hears the calm robot and its answers come back before anything is timed.
    let mut probe = 1_000_000u64;
    loop {
        let mut msg = observation(probe);
        msg.robot = "calm".into();
        calm.put("hcswarm/flood/robot/calm/obs", msg.to_bytes())
            .await
            .unwrap();
        probe += 1;
        if let Ok(Some(_)) = tokio::time::timeout(Duration::from_millis(100), actions.recv()).await
        {
            break;
        }
    }
    while actions.try_recv().is_ok() {}
    let n = (samples() / 2).max(100) as u64;
    let mut phase = async |first: u64| {
        let (mut times, mut missed) = (Vec::new(), 0);
        for seq in first..first + n {
            let mut msg = observation(seq);
            msg.robot = "calm".into();
            let sent = Instant::now();
            calm.put("hcswarm/flood/robot/calm/obs", msg.to_bytes())
                .await
                .unwrap();
            let answered = loop {
                match tokio::time::timeout(Duration::from_millis(50), actions.recv()).await {
                    Ok(Some((at, a))) if a.seq == seq => break Some(at),
                    Ok(Some(_)) => continue,
                    _ => break None,
                }
            };
            match answered {
                Some(at) => times.push(at - sent),
                None => missed += 1,
            }
            tokio::time::sleep(Duration::from_millis(20).saturating_sub(sent.elapsed())).await;
        }
        times.sort();
        (times, missed)
    };
    let (quiet, quiet_missed) = phase(0).await;
    let flooder = open().await.unwrap();
    let publisher = flooder.clone();
    // 100x the calm robot's rate: 5000 observations a second, five every millisecond.
    let flooding = tokio::spawn(async move {
        let mut seq = 0u64;
        let mut tick = tokio::time::interval(Duration::from_millis(1));
        loop {
            tick.tick().await;
            for _ in 0..5 {
                let mut msg = observation(seq);
                msg.robot = "flood".into();
                let _ = publisher
                    .put("hcswarm/flood/robot/flood/obs", msg.to_bytes())
                    .await;
                seq += 1;
            }
        }
    });
    // The flood is under way before the calm robot's phase starts.
    let heard = server.metrics().observations.get();
    while server.metrics().observations.get() < heard + 500 {
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    let (flooded, flooded_missed) = phase(n).await;
    flooding.abort();
    let _ = flooder.close().await;
    let _ = calm.close().await;
    server.shutdown().await;
    println!("\n| 50 Hz robot, round trip | p50 (us) | p99 (us) | missed (of {n}) |");
    println!("|---|---|---|---|");
    println!(
        "| alone | {:.0} | {:.0} | {quiet_missed} |",
        percentile(&quiet, 0.5),
        percentile(&quiet, 0.99)
    );
    println!(
        "| beside a robot at 100x its rate | {:.0} | {:.0} | {flooded_missed} |",
        percentile(&flooded, 0.5),
        percentile(&flooded, 0.99)
    );
    println!(
        "flood / alone: p50 {:.2}x, p99 {:.2}x",
        percentile(&flooded, 0.5) / percentile(&quiet, 0.5),
        percentile(&flooded, 0.99) / percentile(&quiet, 0.99)
    );
}

fn main() {
    let runtime = tokio::runtime::Runtime::new().unwrap();
    if let Ok(endpoint) = std::env::var(CHILD_ENV) {
        runtime.block_on(client(&endpoint));
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    if std::env::var("HCSWARM_BENCH_ONLY").as_deref() != Ok("flood") {
        engine_figures(dir.path());
    }
    if std::env::var("HCSWARM_BENCH_ONLY").as_deref() == Ok("flood") {
        runtime.block_on(flood_figures(dir.path()));
        return;
    }
    runtime.block_on(zenoh_figures(dir.path()));
    runtime.block_on(flood_figures(dir.path()));
}
