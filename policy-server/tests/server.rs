//! The policy server for real: Zenoh sessions on loopback, the admin API over a real
//! socket, bundles run by tract.

use hcswarm_bundle::fixtures::{FixtureSpec, write_fixture_bundle};
use hcswarm_bundle::onnx::{Activation, Mlp, actor_onnx};
use hcswarm_bundle::{read_bundle, sha256_hex};
use hcswarm_core::{
    ActionMsg, OBSERVATION_LAYOUT_VERSION, ObservationMsg, Task, WIRE_VERSION, WireMessage,
    observation_size,
};
use hcswarm_inference::{BatchInput, Engine};
use hcswarm_policy_server::{DropReason, PolicyServer, ServerConfig, ZenohEndpoints, zenoh_config};
use hcswarm_transport::loopback::ANY_LOOPBACK_PORT;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::time::Duration;
use tokio::sync::mpsc;
use tokio::time::timeout;
use zenoh::qos::CongestionControl;

const SWARM: &str = "test";
const TOKEN: &str = "s3cret";
const STEP: Duration = Duration::from_secs(20);

struct Harness {
    server: Option<PolicyServer>,
    client: zenoh::Session,
    /// The server's Zenoh endpoint, for more client sessions.
    endpoint: String,
    http: reqwest::Client,
    base: String,
    actions: mpsc::UnboundedReceiver<ActionMsg>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

fn fixture(root: &Path, spec: &FixtureSpec) -> PathBuf {
    let dir = root.join(format!("{}-{}", spec.name, spec.version));
    write_fixture_bundle(&dir, spec).unwrap();
    dir
}

async fn start(repository: &Path, initial: Option<PathBuf>, max_upload: usize) -> Harness {
    start_serving(repository, initial, max_upload, None).await
}

async fn start_serving(
    repository: &Path,
    initial: Option<PathBuf>,
    max_upload: usize,
    robots: Option<Vec<String>>,
) -> Harness {
    let mut config = ServerConfig::new(SWARM, repository.to_owned(), TOKEN);
    config.initial_bundle = initial;
    config.admin_addr = "127.0.0.1:0".parse().unwrap();
    config.max_upload_bytes = max_upload;
    config.robots = robots;
    config.zenoh = ZenohEndpoints::new(&[ANY_LOOPBACK_PORT.to_owned()], &[]);
    let server = timeout(STEP, PolicyServer::start(config))
        .await
        .unwrap()
        .unwrap();
    let endpoint = server.zenoh_listening().remove(0);
    let client_config = zenoh_config(&ZenohEndpoints {
        listen: vec![],
        connect: vec![endpoint.clone()],
        low_latency: false,
        mode: Default::default(),
        security: Default::default(),
    })
    .unwrap();
    let client = timeout(STEP, zenoh::open(client_config))
        .await
        .unwrap()
        .unwrap();
    let (tx, actions) = mpsc::unbounded_channel();
    let subscriber = client
        .declare_subscriber(format!("hcswarm/{SWARM}/robot/*/action"))
        .callback(move |sample| {
            let msg = ActionMsg::from_bytes(&sample.payload().to_bytes())
                .expect("server sends valid actions");
            let _ = tx.send(msg);
        })
        .await
        .unwrap();
    let base = format!("http://{}", server.admin_addr);
    let mut h = Harness {
        server: Some(server),
        client,
        endpoint,
        http: reqwest::Client::new(),
        base,
        actions,
        _subscriber: subscriber,
    };
    h.wait_until_connected().await;
    h
}

fn observation(robot: &str, episode: u64, seq: u64, task: Task) -> ObservationMsg {
    let d = observation_size(task);
    let salt = robot.bytes().map(u64::from).sum::<u64>();
    ObservationMsg {
        wire: WIRE_VERSION,
        robot: robot.into(),
        episode,
        seq,
        stamp_ns: 0,
        task,
        layout: OBSERVATION_LAYOUT_VERSION,
        obs: (0..d)
            .map(|i| ((((i as u64 * 31 + seq * 7 + salt * 13) % 101) as f32) / 50.0) - 1.0)
            .collect(),
    }
}

impl Harness {
    fn server(&self) -> &PolicyServer {
        self.server.as_ref().unwrap()
    }

    async fn publish(&self, msg: &ObservationMsg) {
        let key = format!("hcswarm/{SWARM}/robot/{}/obs", msg.robot);
        self.client
            .put(key, msg.to_bytes())
            .congestion_control(CongestionControl::Block)
            .await
            .unwrap();
    }

    /// Publishes probe observations until the server has received one: Zenoh has connected.
    async fn wait_until_connected(&mut self) {
        let deadline = tokio::time::Instant::now() + STEP;
        let mut seq = 0;
        while self.server().metrics().observations.get() == 0 {
            assert!(
                tokio::time::Instant::now() < deadline,
                "the server never heard the client"
            );
            self.publish(&observation("probe", 0, seq, Task::Rendezvous))
                .await;
            seq += 1;
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        // Forget the probes' answers: every probe the server heard is settled (answered, or
        // dropped for a reason it counts, e.g. no bundle yet) and every answer received.
        let deadline = tokio::time::Instant::now() + STEP;
        let mut drained = 0;
        loop {
            let m = self.server().metrics();
            let (heard, answered) = (m.observations.get(), m.actions.get());
            let dropped: u64 = DropReason::ALL
                .iter()
                .filter(|r| !matches!(r, DropReason::Malformed | DropReason::WireVersion))
                .map(|&r| m.dropped(r))
                .sum();
            if answered + dropped >= heard && drained >= answered {
                break;
            }
            assert!(
                tokio::time::Instant::now() < deadline,
                "the probes' answers never came: {drained} of {answered}"
            );
            if let Ok(Some(_)) = timeout(Duration::from_millis(20), self.actions.recv()).await {
                drained += 1;
            }
        }
    }

    async fn collect(&mut self, count: usize) -> Vec<ActionMsg> {
        let mut out = Vec::with_capacity(count);
        while out.len() < count {
            match timeout(STEP, self.actions.recv()).await {
                Ok(Some(a)) => out.push(a),
                _ => panic!("only {} of {count} actions arrived", out.len()),
            }
        }
        out
    }

    async fn upload(
        &self,
        name: &str,
        version: &str,
        files: &[(String, Vec<u8>)],
        token: Option<&str>,
    ) -> (u16, serde_json::Value) {
        let mut form = reqwest::multipart::Form::new();
        for (file, bytes) in files {
            form = form.part(
                file.clone(),
                reqwest::multipart::Part::bytes(bytes.clone()).file_name(file.clone()),
            );
        }
        let mut req = self
            .http
            .post(format!(
                "{}/v2/repository/models/{name}/versions/{version}",
                self.base
            ))
            .multipart(form);
        if let Some(t) = token {
            req = req.bearer_auth(t);
        }
        let resp = timeout(STEP, req.send()).await.unwrap().unwrap();
        let status = resp.status().as_u16();
        (status, resp.json().await.unwrap_or(serde_json::Value::Null))
    }

    async fn post(&self, path: &str) -> (u16, serde_json::Value) {
        let resp = timeout(
            STEP,
            self.http
                .post(format!("{}{path}", self.base))
                .bearer_auth(TOKEN)
                .send(),
        )
        .await
        .unwrap()
        .unwrap();
        let status = resp.status().as_u16();
        (status, resp.json().await.unwrap_or(serde_json::Value::Null))
    }

    async fn get(&self, path: &str) -> (u16, String) {
        let resp = timeout(STEP, self.http.get(format!("{}{path}", self.base)).send())
            .await
            .unwrap()
            .unwrap();
        (resp.status().as_u16(), resp.text().await.unwrap())
    }

    async fn stop(&mut self) {
        if let Some(server) = self.server.take() {
            timeout(STEP, server.shutdown()).await.unwrap();
        }
    }
}

/// One robot's action from actor `actor` of a bundle without consensus (H = 1).
fn single_action(engine: &Engine, actor: usize, obs: &[f32]) -> [f32; 2] {
    let input = BatchInput {
        obs,
        history: obs,
        batch: 1,
    };
    engine.infer(actor, &input).unwrap().actions[0]
}

/// Files of an upload: name and bytes.
type Files = Vec<(String, Vec<u8>)>;

/// A bundle's files as an upload: manifest.json plus every listed file.
fn bundle_files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut files = vec![(
        "manifest.json".to_owned(),
        std::fs::read(dir.join("manifest.json")).unwrap(),
    )];
    let bundle = read_bundle(dir).unwrap();
    files.extend(bundle.files);
    files
}

/// Expected actions computed one observation at a time, straight through tract.
fn expected_actions(
    bundle_dir: &Path,
    per_robot: &BTreeMap<String, Vec<ObservationMsg>>,
) -> HashMap<(String, u64), [f32; 2]> {
    let bundle = read_bundle(bundle_dir).unwrap();
    let engine = Engine::load(&bundle, None).unwrap();
    let h = bundle.manifest.history;
    let mut out = HashMap::new();
    for (robot, msgs) in per_robot {
        let mut rows: Vec<Vec<f32>> = Vec::new();
        for m in msgs {
            if rows.is_empty() {
                rows = vec![m.obs.clone(); h];
            } else {
                rows.insert(0, m.obs.clone());
                rows.truncate(h);
            }
            let history: Vec<f32> = rows.concat();
            let result = engine
                .infer(
                    0,
                    &BatchInput {
                        obs: &m.obs,
                        history: &history,
                        batch: 1,
                    },
                )
                .unwrap();
            out.insert((robot.clone(), m.seq), result.actions[0]);
        }
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn answers_every_observation_exactly_once_with_the_bundles_action() {
    let dir = tempfile::tempdir().unwrap();
    let v1 = fixture(
        dir.path(),
        &FixtureSpec::hcmarl("rdv", "1", Task::Rendezvous, 11),
    );
    let mut h = start(&dir.path().join("repo"), Some(v1.clone()), 1 << 20).await;
    let robots = ["r0", "r1", "r2"];
    let steps = 200;
    let mut sent: BTreeMap<String, Vec<ObservationMsg>> = BTreeMap::new();
    // Tick by tick, as runtimes send: every robot's observation, then their answers.
    let mut actions = Vec::new();
    for seq in 0..steps {
        for r in robots {
            let msg = observation(r, 1, seq, Task::Rendezvous);
            h.publish(&msg).await;
            sent.entry(r.to_owned()).or_default().push(msg);
        }
        actions.extend(h.collect(robots.len()).await);
    }
    let mut seen = HashMap::new();
    for a in &actions {
        assert_eq!((a.bundle.as_str(), a.bundle_version.as_str()), ("rdv", "1"));
        assert_eq!(a.classes.len(), 3, "one class per consensus layer");
        assert!(
            seen.insert((a.robot.clone(), a.seq), a.action).is_none(),
            "duplicate answer {}/{}",
            a.robot,
            a.seq
        );
    }
    // The quiet window under test: a duplicate answer would arrive within it.
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(
        h.actions.try_recv().is_err(),
        "more actions than observations"
    );
    let expected = expected_actions(&v1, &sent);
    assert_eq!(seen.len(), expected.len());
    for (key, want) in &expected {
        let got = seen[key];
        for j in 0..2 {
            assert!(
                (got[j] - want[j]).abs() <= 1e-5,
                "{key:?}: {got:?} vs {want:?}"
            );
        }
    }
    let metrics = h.get("/metrics").await.1;
    assert!(
        metrics.contains("hcswarm_policy_inference_seconds_bucket"),
        "{metrics}"
    );
    // Every answered observation passed every hop inside the server (probes included); the
    // wire hop needs the robot's stamp, which these observations leave at 0.
    let answered = robots.len() * steps as usize;
    for hop in ["queue", "prepare", "inference", "publish"] {
        let line = format!("hcswarm_policy_hop_seconds_count{{hop=\"{hop}\"}} ");
        let count: usize = metrics
            .lines()
            .find_map(|l| l.strip_prefix(&line))
            .unwrap_or_else(|| panic!("no {line} in {metrics}"))
            .trim()
            .parse()
            .unwrap();
        assert!(count >= answered, "{hop}: {count} of {answered}");
    }
    assert!(
        metrics.contains("hcswarm_policy_hop_seconds_count{hop=\"wire\"} 0"),
        "{metrics}"
    );
    h.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hot_swap_and_rollback_under_load_lose_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let v1 = fixture(
        dir.path(),
        &FixtureSpec::hcmarl("rdv", "1", Task::Rendezvous, 1),
    );
    let v2 = fixture(
        dir.path(),
        &FixtureSpec::hcmarl("rdv", "2", Task::Rendezvous, 2),
    );
    let mut h = start(&dir.path().join("repo"), Some(v1), 1 << 20).await;

    // Stream observations from a second task while the admin calls run, tick by tick as
    // runtimes do: both robots' observations, then both answers; until 100 ticks after the
    // rollback (however long the validations take), at least 600.
    let publisher = h.client.clone();
    let rolled_back = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let done = rolled_back.clone();
    let streaming = tokio::spawn(async move {
        let (tx, mut answered) = mpsc::unbounded_channel();
        let _answers = publisher
            .declare_subscriber(format!("hcswarm/{SWARM}/robot/*/action"))
            .callback(move |sample| {
                if let Ok(a) = ActionMsg::from_bytes(&sample.payload().to_bytes()) {
                    let _ = tx.send(a.seq);
                }
            })
            .await
            .unwrap();
        let mut after = 0;
        let mut seq = 0u64;
        while seq < 600 || after < 100 {
            if done.load(std::sync::atomic::Ordering::Acquire) {
                after += 1;
            }
            for r in ["a", "b"] {
                let msg = observation(r, 1, seq, Task::Rendezvous);
                publisher
                    .put(format!("hcswarm/{SWARM}/robot/{r}/obs"), msg.to_bytes())
                    .congestion_control(CongestionControl::Block)
                    .await
                    .unwrap();
            }
            let mut got = 0;
            while got < 2 {
                let s = timeout(STEP, answered.recv()).await.unwrap().unwrap();
                got += usize::from(s == seq);
            }
            seq += 1;
        }
        seq
    });
    tokio::time::sleep(Duration::from_millis(60)).await;
    let (status, body) = h.upload("rdv", "2", &bundle_files(&v2), Some(TOKEN)).await;
    assert_eq!(status, 201, "{body}");
    let (status, body) = h
        .post("/v2/repository/models/rdv/versions/2/activate")
        .await;
    assert_eq!(status, 200, "{body}");
    assert_eq!(body["active"]["version"], "2");
    tokio::time::sleep(Duration::from_millis(60)).await;
    let (status, body) = h.post("/v2/repository/rollback").await;
    assert_eq!(status, 200, "{body}");
    assert_eq!(body["active"]["version"], "1");
    rolled_back.store(true, std::sync::atomic::Ordering::Release);
    let ticks = timeout(Duration::from_secs(60), streaming)
        .await
        .unwrap()
        .unwrap();

    let actions = h.collect(2 * ticks as usize).await;
    let mut versions: HashMap<String, Vec<(u64, String)>> = HashMap::new();
    for a in actions {
        versions
            .entry(a.robot.clone())
            .or_default()
            .push((a.seq, a.bundle_version.clone()));
    }
    for (robot, mut v) in versions {
        v.sort();
        let seqs: Vec<u64> = v.iter().map(|x| x.0).collect();
        assert_eq!(
            seqs,
            (0..ticks).collect::<Vec<_>>(),
            "robot {robot}: every observation answered once"
        );
        let mut switches: Vec<String> = v.iter().map(|x| x.1.clone()).collect();
        switches.dedup();
        assert_eq!(
            switches,
            ["1", "2", "1"],
            "robot {robot}: one switch to v2, one back"
        );
    }
    assert_eq!(h.server().active(), Some(("rdv".into(), "1".into())));
    h.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_uploads_are_refused_and_the_active_bundle_keeps_serving() {
    let dir = tempfile::tempdir().unwrap();
    let v1 = fixture(
        dir.path(),
        &FixtureSpec::mappo("nav", "1", Task::Navigation, 5),
    );
    let mut h = start(&dir.path().join("repo"), Some(v1.clone()), 256 << 10).await;
    let good = fixture(
        dir.path(),
        &FixtureSpec::mappo("nav", "2", Task::Navigation, 6),
    );
    let good_files = bundle_files(&good);

    // Rewrites one file and, unless `keep_checksum`, the manifest's checksum of it.
    let tamper = |file: &str, bytes: Vec<u8>, fix_checksum: bool| -> Vec<(String, Vec<u8>)> {
        let mut files = good_files.clone();
        let mut manifest: serde_json::Value = serde_json::from_slice(&files[0].1).unwrap();
        if fix_checksum {
            manifest["files"][file] = sha256_hex(&bytes).into();
        }
        files[0].1 = serde_json::to_vec(&manifest).unwrap();
        for f in files.iter_mut().filter(|f| f.0 == file) {
            f.1 = bytes.clone();
        }
        files
    };
    let with_manifest = |edit: &dyn Fn(&mut serde_json::Value)| -> Vec<(String, Vec<u8>)> {
        let mut files = good_files.clone();
        let mut manifest: serde_json::Value = serde_json::from_slice(&files[0].1).unwrap();
        edit(&mut manifest);
        files[0].1 = serde_json::to_vec(&manifest).unwrap();
        files
    };
    let obs_dim = observation_size(Task::Navigation);
    let narrow = actor_onnx(
        20,
        None,
        &Mlp::seeded(&[20, 16, 2], Activation::Relu, Some(Activation::Tanh), 1),
    );
    // NaN weights: refused by the weight scan.
    let mut nan_mlp = Mlp::seeded(
        &[obs_dim, 16, 2],
        Activation::Relu,
        Some(Activation::Tanh),
        1,
    );
    nan_mlp.layers[1].bias[0] = f32::NAN;
    let nan_actor = actor_onnx(obs_dim, None, &nan_mlp);
    // Finite weights that overflow to infinity at run time: refused by the trial inference.
    let mut inf_mlp = Mlp::seeded(&[obs_dim, 16, 2], Activation::Relu, None, 1);
    inf_mlp.layers[0].bias.iter_mut().for_each(|b| *b = 3e38);
    inf_mlp.layers[1].weight.iter_mut().for_each(|w| *w = 3e38);
    let inf_actor = actor_onnx(obs_dim, None, &inf_mlp);
    let missing: Vec<(String, Vec<u8>)> = good_files
        .iter()
        .filter(|f| f.0 != "actor.onnx")
        .cloned()
        .collect();
    let mut huge = good_files.clone();
    huge.push(("padding.bin".into(), vec![7u8; 512 << 10]));

    let cases: Vec<(&str, Files, Option<&str>, u16, &str)> = vec![
        (
            "no token",
            good_files.clone(),
            None,
            401,
            "missing bearer token",
        ),
        (
            "wrong token",
            good_files.clone(),
            Some("guess"),
            401,
            "wrong bearer token",
        ),
        (
            "corrupt onnx",
            tamper(
                "actor.onnx",
                b"\x08\x01garbage that is no protobuf".to_vec(),
                true,
            ),
            Some(TOKEN),
            422,
            "not a valid ONNX model",
        ),
        (
            "wrong input shape",
            tamper("actor.onnx", narrow, true),
            Some(TOKEN),
            422,
            "shape",
        ),
        (
            "wrong observation version",
            with_manifest(&|m| m["observation"]["layout"] = 99.into()),
            Some(TOKEN),
            422,
            "layout 99",
        ),
        (
            "nan weights",
            tamper("actor.onnx", nan_actor, true),
            Some(TOKEN),
            422,
            "not all finite",
        ),
        (
            "non-finite output",
            tamper("actor.onnx", inf_actor, true),
            Some(TOKEN),
            422,
            "finite and in [-1, 1]",
        ),
        (
            "checksum mismatch",
            tamper("actor.onnx", b"other bytes".to_vec(), false),
            Some(TOKEN),
            400,
            "checksum mismatch",
        ),
        (
            "missing file",
            missing,
            Some(TOKEN),
            400,
            "no file actor.onnx",
        ),
        (
            "over the limit",
            huge,
            Some(TOKEN),
            413,
            "exceeds the limit",
        ),
        (
            "existing version",
            bundle_files(&v1),
            Some(TOKEN),
            409,
            "already exists",
        ),
    ];
    for (what, files, token, status, message) in cases {
        let version = if what == "existing version" { "1" } else { "2" };
        let (got, body) = h.upload("nav", version, &files, token).await;
        assert_eq!(got, status, "{what}: {body}");
        let error = body["error"].as_str().unwrap_or_default();
        assert!(
            error.contains(message),
            "{what}: {error:?} should mention {message:?}"
        );
        // Still serving the original bundle.
        h.publish(&observation("scout", 3, 0, Task::Navigation))
            .await;
        let answer = h.collect(1).await.remove(0);
        assert_eq!(answer.bundle_version, "1", "{what}");
    }
    let (status, index) = h.get("/v2/repository/index").await;
    assert_eq!(status, 200);
    let index: serde_json::Value = serde_json::from_str(&index).unwrap();
    assert_eq!(
        index.as_array().unwrap().len(),
        1,
        "no refused upload was stored: {index}"
    );
    assert!(
        std::fs::read_dir(dir.path().join("repo/incoming"))
            .unwrap()
            .next()
            .is_none(),
        "staging cleaned up"
    );

    // Malformed and wrong-version messages are dropped and counted.
    h.client
        .put(
            format!("hcswarm/{SWARM}/robot/x/obs"),
            b"not msgpack".to_vec(),
        )
        .await
        .unwrap();
    let mut old = observation("x", 0, 0, Task::Navigation);
    old.wire = 0;
    h.client
        .put(format!("hcswarm/{SWARM}/robot/x/obs"), old.to_bytes())
        .await
        .unwrap();
    let wrong_task = observation("x", 0, 1, Task::Rendezvous);
    h.publish(&wrong_task).await;
    let deadline = tokio::time::Instant::now() + STEP;
    loop {
        let m = h.server().metrics();
        if m.dropped(DropReason::Malformed) + m.dropped(DropReason::WireVersion) >= 2
            && m.dropped(DropReason::Mismatch) >= 1
        {
            break;
        }
        assert!(
            tokio::time::Instant::now() < deadline,
            "the drops were not counted"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let m = h.server().metrics();
    assert_eq!(m.dropped(DropReason::Malformed), 1);
    assert_eq!(m.dropped(DropReason::WireVersion), 1);
    assert!(m.dropped(DropReason::Mismatch) >= 1);
    h.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn restart_keeps_the_repository_and_the_active_version() {
    let dir = tempfile::tempdir().unwrap();
    let repo = dir.path().join("repo");
    let v1 = fixture(
        dir.path(),
        &FixtureSpec::hcmarl("pp", "1", Task::PredatorPrey, 3),
    );
    let v2 = fixture(
        dir.path(),
        &FixtureSpec::hcmarl("pp", "2", Task::PredatorPrey, 4),
    );
    let mut h = start(&repo, Some(v1), 1 << 20).await;
    let (status, body) = h.upload("pp", "2", &bundle_files(&v2), Some(TOKEN)).await;
    assert_eq!(status, 201, "{body}");
    let (status, _) = h.post("/v2/repository/models/pp/versions/2/activate").await;
    assert_eq!(status, 200);
    // The active version cannot be deleted; the inactive one can.
    let resp = h
        .http
        .delete(format!("{}/v2/repository/models/pp/versions/2", h.base))
        .bearer_auth(TOKEN)
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status().as_u16(), 409);
    h.stop().await;

    let mut h = start(&repo, None, 1 << 20).await;
    assert_eq!(h.server().active(), Some(("pp".into(), "2".into())));
    let (status, ready) = h.get("/v2/health/ready").await;
    assert_eq!(status, 200, "{ready}");
    h.publish(&observation("r", 0, 0, Task::PredatorPrey)).await;
    assert_eq!(h.collect(1).await[0].bundle_version, "2");
    let (status, body) = h.post("/v2/repository/rollback").await;
    assert_eq!(
        (status, body["active"]["version"].as_str()),
        (200, Some("1")),
        "history survived the restart"
    );
    let resp = h
        .http
        .delete(format!("{}/v2/repository/models/pp/versions/2", h.base))
        .bearer_auth(TOKEN)
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status().as_u16(), 204);
    h.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_index_and_openapi_describe_the_api() {
    let dir = tempfile::tempdir().unwrap();
    let mut h = start(&dir.path().join("repo"), None, 1 << 20).await;
    assert_eq!(h.get("/v2/health/live").await.0, 200);
    assert_eq!(h.get("/v2/health/ready").await.0, 503, "nothing active yet");
    let (status, doc) = h.get("/openapi.json").await;
    assert_eq!(status, 200);
    let doc: serde_json::Value = serde_json::from_str(&doc).unwrap();
    for path in [
        "/v2",
        "/v2/health/live",
        "/v2/health/ready",
        "/v2/repository/index",
        "/v2/repository/models/{name}/versions/{version}",
        "/v2/repository/models/{name}/versions/{version}/activate",
        "/v2/repository/rollback",
        "/metrics",
        "/openapi.json",
    ] {
        assert!(doc["paths"].get(path).is_some(), "OpenAPI lacks {path}");
    }
    let (status, body) = h.post("/v2/repository/rollback").await;
    assert_eq!(status, 404, "{body}");
    let (status, body) = h
        .post("/v2/repository/models/none/versions/1/activate")
        .await;
    assert_eq!(status, 404, "{body}");
    assert!(body["error"].as_str().unwrap().contains("does not exist"));
    h.stop().await;
}

#[test]
fn inferring_each_robot_on_its_own_gives_the_same_bits_whatever_the_batch() {
    // `reproducible` serving: a robot's answer from a batch of any size and position is
    // its answer alone, to the bit, consensus and classes included.
    let dir = tempfile::tempdir().unwrap();
    let path = fixture(
        dir.path(),
        &FixtureSpec::hcmarl("rep", "1", Task::Navigation, 5),
    );
    let bundle = read_bundle(&path).unwrap();
    let engine = Engine::load(&bundle, None).unwrap();
    let h = bundle.manifest.history;
    let n = 20;
    let robots: Vec<ObservationMsg> = (0..n)
        .map(|i| observation(&format!("r{i}"), 0, i as u64, Task::Navigation))
        .collect();
    let obs: Vec<f32> = robots.iter().flat_map(|m| m.obs.clone()).collect();
    let history: Vec<f32> = robots.iter().flat_map(|m| m.obs.repeat(h)).collect();
    let d = obs.len() / n;
    let alone: Vec<_> = (0..n)
        .map(|i| {
            engine
                .infer(
                    0,
                    &BatchInput {
                        obs: &obs[i * d..(i + 1) * d],
                        history: &history[i * h * d..(i + 1) * h * d],
                        batch: 1,
                    },
                )
                .unwrap()
        })
        .collect();
    for (lo, hi) in [(0, n), (3, 10), (7, 8)] {
        let each = engine
            .infer_each(
                0,
                &BatchInput {
                    obs: &obs[lo * d..hi * d],
                    history: &history[lo * h * d..hi * h * d],
                    batch: hi - lo,
                },
            )
            .unwrap();
        for (k, i) in (lo..hi).enumerate() {
            let bits = |a: [f32; 2]| a.map(f32::to_bits);
            assert_eq!(
                bits(each.actions[k]),
                bits(alone[i].actions[0]),
                "robot {i}"
            );
            assert_eq!(each.classes[k], alone[i].classes[0], "robot {i}");
        }
    }
}

#[test]
fn bundles_with_one_actor_per_agent_index_use_each_actor() {
    let dir = tempfile::tempdir().unwrap();
    let mut spec = FixtureSpec::mappo("happo", "1", Task::Navigation, 8);
    spec.actors = 3;
    let path = fixture(dir.path(), &spec);
    let bundle = read_bundle(&path).unwrap();
    assert_eq!(
        bundle.files.len(),
        3,
        "actor_0.onnx, actor_1.onnx, actor_2.onnx"
    );
    let engine = Engine::load(&bundle, None).unwrap();
    assert_eq!(engine.actor_count(), 3);
    let obs = observation("r", 0, 0, Task::Navigation).obs;
    let (_, actors) = spec.networks();
    for (i, mlp) in actors.iter().enumerate() {
        let got = single_action(&engine, i, &obs);
        let want = mlp.forward(&obs);
        assert!(
            (got[0] - want[0]).abs() <= 1e-5 && (got[1] - want[1]).abs() <= 1e-5,
            "actor {i}"
        );
    }
    let a0 = single_action(&engine, 0, &obs);
    let a1 = single_action(&engine, 1, &obs);
    assert_ne!(a0, a1, "different agent indices run different actors");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serves_only_the_listed_robots_with_their_agent_index() {
    let dir = tempfile::tempdir().unwrap();
    let mut spec = FixtureSpec::mappo("team", "1", Task::Rendezvous, 2);
    spec.actors = 2;
    let bundle_dir = fixture(dir.path(), &spec);
    let robots = vec!["probe".to_owned(), "b".to_owned()];
    let mut h = start_serving(
        &dir.path().join("repo"),
        Some(bundle_dir.clone()),
        1 << 20,
        Some(robots),
    )
    .await;
    let a = observation("a", 0, 0, Task::Rendezvous);
    let b = observation("b", 0, 0, Task::Rendezvous);
    h.publish(&a).await;
    h.publish(&b).await;
    let answers = h.collect(1).await;
    assert_eq!(answers[0].robot, "b", "robot a is not served");
    // The quiet window under test: an answer to robot a would arrive within it.
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(h.actions.try_recv().is_err(), "robot a got an answer");
    // "b" is second in the list: agent index 1, the second actor.
    let engine = Engine::load(&read_bundle(&bundle_dir).unwrap(), None).unwrap();
    let want = single_action(&engine, 1, &b.obs);
    let got = answers[0].action;
    assert!((got[0] - want[0]).abs() <= 1e-5 && (got[1] - want[1]).abs() <= 1e-5);
    h.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flooding_robot_costs_the_others_no_answer() {
    let dir = tempfile::tempdir().unwrap();
    let v1 = fixture(
        dir.path(),
        &FixtureSpec::hcmarl("rdv", "1", Task::Rendezvous, 3),
    );
    let mut h = start(&dir.path().join("repo"), Some(v1), 1 << 20).await;
    // Each robot on a session (a link) of its own, as on the floor.
    let open = || {
        zenoh::open(
            zenoh_config(&ZenohEndpoints {
                listen: vec![],
                connect: vec![h.endpoint.clone()],
                low_latency: false,
                mode: Default::default(),
                security: Default::default(),
            })
            .unwrap(),
        )
    };
    let calm = open().await.unwrap();
    let (tx, mut calm_actions) = mpsc::unbounded_channel();
    let _calm_answers = calm
        .declare_subscriber(format!("hcswarm/{SWARM}/robot/calm/action"))
        .callback(move |sample| {
            let _ = tx.send(ActionMsg::from_bytes(&sample.payload().to_bytes()).unwrap());
        })
        .await
        .unwrap();
    // One robot publishes as fast as its link takes it, for the whole test.
    let publisher = open().await.unwrap();
    let flooder = publisher.clone();
    let flooding = tokio::spawn(async move {
        for seq in 0..20_000u64 {
            let msg = observation("flood", 1, seq, Task::Rendezvous);
            publisher
                .put(format!("hcswarm/{SWARM}/robot/flood/obs"), msg.to_bytes())
                .await
                .unwrap();
            if seq % 64 == 0 {
                tokio::task::yield_now().await;
            }
        }
    });
    // The flood is under way before the calm robot starts.
    let deadline = tokio::time::Instant::now() + STEP;
    while h.server().metrics().observations.get() < 100 {
        assert!(
            tokio::time::Instant::now() < deadline,
            "the flood never arrived"
        );
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    // The calm robot ticks at 50 Hz: every tick is answered.
    for seq in 0..50u64 {
        let msg = observation("calm", 1, seq, Task::Rendezvous);
        calm.put(format!("hcswarm/{SWARM}/robot/calm/obs"), msg.to_bytes())
            .congestion_control(CongestionControl::Block)
            .await
            .unwrap();
        let a = timeout(STEP, calm_actions.recv()).await.unwrap().unwrap();
        assert_eq!(a.seq, seq);
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    flooding.abort();
    let _ = flooder.close().await;
    let _ = calm.close().await;
    let metrics = h.get("/metrics").await.1;
    let dropped = |reason: &str| -> u64 {
        let prefix = format!("hcswarm_policy_dropped_total{{reason=\"{reason}\"}} ");
        metrics
            .lines()
            .find_map(|l| l.strip_prefix(&prefix))
            .map_or(0, |v| v.trim().parse().unwrap())
    };
    assert!(
        dropped("superseded") + dropped("overflow") > 0,
        "the flood was absorbed in its own slot: {metrics}"
    );
    h.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn agent_indices_come_from_robot_ids_not_arrival_order() {
    let dir = tempfile::tempdir().unwrap();
    let mut spec = FixtureSpec::mappo("happo", "1", Task::Rendezvous, 5);
    spec.actors = 2;
    let bundle_dir = fixture(dir.path(), &spec);
    let mut h = start(&dir.path().join("repo"), Some(bundle_dir.clone()), 1 << 20).await;
    // robot-1 first, then robot-0, in one burst (one batch), then a robot with no index.
    let one = observation("robot-1", 0, 0, Task::Rendezvous);
    let zero = observation("robot-0", 0, 0, Task::Rendezvous);
    let visitor = observation("visitor", 0, 0, Task::Rendezvous);
    h.publish(&one).await;
    h.publish(&zero).await;
    h.publish(&visitor).await;
    let answers = h.collect(2).await;
    // The quiet window under test: an answer to the visitor would arrive within it.
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(h.actions.try_recv().is_err(), "the visitor got an answer");
    let engine = Engine::load(&read_bundle(&bundle_dir).unwrap(), None).unwrap();
    for a in &answers {
        let (actor, obs) = match a.robot.as_str() {
            "robot-0" => (0, &zero.obs),
            "robot-1" => (1, &one.obs),
            other => panic!("answered {other}"),
        };
        let want = single_action(&engine, actor, obs);
        assert!(
            (a.action[0] - want[0]).abs() <= 1e-5 && (a.action[1] - want[1]).abs() <= 1e-5,
            "{} ran actor {actor}",
            a.robot
        );
    }
    // The visitor and the harness's "probe" observations have no agent index.
    let metrics = h.get("/metrics").await.1;
    let unknown: u64 = metrics
        .lines()
        .find_map(|l| l.strip_prefix("hcswarm_policy_dropped_total{reason=\"unknown_agent\"} "))
        .map_or(0, |v| v.trim().parse().unwrap());
    assert!(unknown >= 1, "{metrics}");
    h.stop().await;
}

#[test]
fn a_model_whose_output_no_node_defines_is_refused_not_a_panic() {
    // The fuzzer's find (fuzz/regressions/onnx_model/): tract's parser panicked on it.
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/regressions/onnx_model");
    let mut crashes = 0;
    for entry in std::fs::read_dir(dir).unwrap() {
        let bytes = std::fs::read(entry.unwrap().path()).unwrap();
        let spec = FixtureSpec::mappo("crash", "1", Task::Rendezvous, 1);
        let mut manifest = spec.manifest();
        manifest
            .files
            .insert("actor.onnx".into(), hcswarm_bundle::sha256_hex(&bytes));
        let files = BTreeMap::from([("actor.onnx".to_owned(), bytes)]);
        let bundle = hcswarm_bundle::BundleFiles::verify(manifest, files).unwrap();
        let err = Engine::load(&bundle, None).err().expect("refused");
        assert!(err.to_string().contains("defined by no node"), "{err}");
        crashes += 1;
    }
    assert!(crashes > 0);
}
