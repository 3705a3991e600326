//! The live view in a real browser: Debian's Chromium, headless, driven over WebDriver
//! (chromedriver) by fantoccini. A real-time swarm (simulator node, policy server, one
//! runtime per robot) runs with the view attached; the page must show the robots moving and
//! swap the policy server's bundle from its own button.

use fantoccini::{ClientBuilder, Locator};
use hcswarm_core::Task;
use hcswarm_stack::StackBuilder;
use hcswarm_task::TaskConfig;
use hcswarm_view::ViewConfig;
use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const SWARM: &str = "view";
const TOKEN: &str = "view-secret-token";

fn models() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models")
}

/// chromedriver on a port of its choosing, killed when dropped.
struct Driver {
    child: Child,
    url: String,
}

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn find_program(names: &[&str]) -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .flat_map(|dir| names.iter().map(move |n| dir.join(n)))
        .find(|p| p.is_file())
}

fn start_driver() -> (Driver, PathBuf) {
    let missing = "the browser test needs Debian's Chromium and its WebDriver: \
                   apt-get install -y chromium chromium-driver (.ci/run installs them)";
    let driver = find_program(&["chromedriver"])
        .unwrap_or_else(|| panic!("no chromedriver on PATH: {missing}"));
    let browser = find_program(&["chromium", "chromium-browser", "google-chrome"])
        .unwrap_or_else(|| panic!("no chromium on PATH: {missing}"));
    // Port 0: chromedriver binds a free port itself and says which on its first line
    // ("ChromeDriver was started successfully on port N.").
    let mut child = Command::new(driver)
        .arg("--port=0")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("starting chromedriver");
    let mut lines = BufReader::new(child.stdout.take().expect("piped")).lines();
    let port: u16 = lines
        .by_ref()
        .map_while(Result::ok)
        .find_map(|line| {
            let (_, rest) = line.split_once("started successfully on port ")?;
            rest.trim_end_matches('.').trim().parse().ok()
        })
        .expect("chromedriver names its port");
    // Keep draining its output so it never blocks on a full pipe.
    std::thread::spawn(move || lines.for_each(drop));
    let url = format!("http://127.0.0.1:{port}");
    // Ready when it answers its status.
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        if reqwest::blocking::get(format!("{url}/status")).is_ok_and(|r| r.status().is_success()) {
            break;
        }
        assert!(Instant::now() < deadline, "chromedriver did not start");
        std::thread::sleep(Duration::from_millis(100));
    }
    (Driver { child, url }, browser)
}

/// Polls `f` until it gives `Some`, at most `within`.
async fn eventually<T, F, Fut>(within: Duration, what: &str, mut f: F) -> T
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Option<T>>,
{
    let deadline = Instant::now() + within;
    loop {
        if let Some(v) = f().await {
            return v;
        }
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

fn positions(state: &Value) -> Vec<(String, f64, f64)> {
    state["robots"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|r| {
            let pose = r["pose"].as_array()?;
            Some((
                r["id"].as_str()?.to_owned(),
                pose.first()?.as_f64()?,
                pose.get(1)?.as_f64()?,
            ))
        })
        .collect()
}

#[test]
fn the_page_shows_the_swarm_driving_and_swaps_its_bundle() {
    let _turn = crate::timed_stack_turn();
    let (driver, browser) = start_driver();
    let tokio = tokio::runtime::Runtime::new().unwrap();

    // The swarm as `hcswarm demo --view` runs it: the policy server with the MAPPO bundle
    // (and the HC-MARL one in its repository), a real-time simulator node, three runtimes
    // and the view on a port of its own.
    let mut view_config = ViewConfig::new(SWARM);
    view_config.http = "127.0.0.1:0".parse().unwrap();
    let stack = StackBuilder::new(SWARM, TaskConfig::new(Task::Navigation, 3))
        .bundle(models().join("mappo-navigation-3/3"))
        .upload(vec![models().join("hcmarl-navigation-3/2")])
        .admin_token(TOKEN)
        .real_time(true)
        .episodes(None)
        .view(view_config)
        .start()
        .unwrap();
    let view = stack.view().unwrap();
    let server = stack.server().unwrap();

    // The token never reaches the page, whatever it asks for.
    for path in ["", "view.js", "api/state", "api/models"] {
        let body = reqwest::blocking::get(format!("{}{path}", view.url()))
            .unwrap()
            .text()
            .unwrap();
        assert!(!body.contains(TOKEN), "/{path} shows the admin token");
    }
    // A POST without the page's header is refused (another origin cannot send it).
    let forged = reqwest::blocking::Client::new()
        .post(format!("{}api/rollback", view.url()))
        .send()
        .unwrap();
    assert_eq!(forged.status().as_u16(), 403);

    let screenshot = std::env::var_os("HCSWARM_VIEW_SCREENSHOT")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_TARGET_TMPDIR")).join("view.png"));
    let url = view.url();
    let result: Result<(), String> = tokio.block_on(async {
        let mut caps = serde_json::Map::new();
        caps.insert(
            "goog:chromeOptions".into(),
            serde_json::json!({
                "binary": browser,
                "args": ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1180,800"],
            }),
        );
        let client = ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
            .capabilities(caps)
            .connect(&driver.url)
            .await
            .map_err(|e| format!("starting a Chromium session: {e}"))?;
        let outcome = async {
            client.goto(&url).await.map_err(|e| e.to_string())?;
            let state = |client: &fantoccini::Client| {
                let client = client.clone();
                async move {
                    client
                        .execute("return window.hcswarm;", vec![])
                        .await
                        .ok()
                }
            };
            // Robots on the page, then moved between two frames a second apart.
            let first = eventually(Duration::from_secs(30), "robots on the page", || async {
                let s = state(&client).await?;
                let p = positions(&s["state"]);
                (p.len() == 3).then_some((s["frames"].as_u64()?, p))
            })
            .await;
            // The measurement window: how far the robots move in a second of drawing.
            tokio::time::sleep(Duration::from_secs(1)).await;
            let s = state(&client).await.ok_or("no page state")?;
            let second = (s["frames"].as_u64().unwrap_or(0), positions(&s["state"]));
            let moved = first
                .1
                .iter()
                .zip(&second.1)
                .map(|(a, b)| (a.1 - b.1).hypot(a.2 - b.2))
                .fold(0.0, f64::max);
            println!(
                "the page drew {} frames in about 1 s; the farthest robot moved {:.1} mm",
                second.0 - first.0,
                moved * 1000.0
            );
            if second.0 <= first.0 + 2 {
                return Err(format!("the page is not live: frames {} then {}", first.0, second.0));
            }
            if moved < 0.001 {
                return Err(format!("no robot moved between two frames: {first:?} {second:?}"));
            }

            // Activate the HC-MARL bundle from its button; the server switches.
            let button = eventually(Duration::from_secs(10), "the model panel", || async {
                client
                    .find(Locator::Css("#activate-hcmarl-navigation-3-2"))
                    .await
                    .ok()
            })
            .await;
            button.click().await.map_err(|e| e.to_string())?;
            eventually(Duration::from_secs(10), "the policy server to switch", || async {
                (server.active() == Some(("hcmarl-navigation-3".into(), "2".into()))).then_some(())
            })
            .await;
            // The robots now get HC-MARL answers, with a consensus class per layer.
            let classes = eventually(Duration::from_secs(10), "consensus classes on the page", || async {
                let s = state(&client).await?;
                let robots = s["state"]["robots"].as_array()?.clone();
                let switched = robots.iter().all(|r| {
                    r["bundle"] == "hcmarl-navigation-3/2"
                        && r["classes"].as_array().is_some_and(|c| !c.is_empty())
                });
                switched.then(|| robots[0]["classes"].as_array().map_or(0, Vec::len))
            })
            .await;
            println!("HC-MARL answers carry {classes} consensus layers");
            // The page with HC-MARL driving for a while (20 more frames): classes per layer
            // beside each robot.
            let drawn = state(&client).await.and_then(|s| s["frames"].as_u64()).unwrap_or(0);
            eventually(Duration::from_secs(20), "20 more frames", || async {
                let s = state(&client).await?;
                (s["frames"].as_u64()? >= drawn + 20).then_some(())
            })
            .await;
            let png = client.screenshot().await.map_err(|e| e.to_string())?;
            std::fs::write(&screenshot, &png).map_err(|e| e.to_string())?;
            println!("screenshot: {}", screenshot.display());
            // A refused action shows the server's own error.
            client
                .execute(
                    "act('/api/activate', {name: 'no-such-bundle', version: '9'}); return true;",
                    vec![],
                )
                .await
                .map_err(|e| e.to_string())?;
            let error = eventually(Duration::from_secs(10), "the refusal on the page", || async {
                let text = client
                    .find(Locator::Id("model-error"))
                    .await
                    .ok()?
                    .text()
                    .await
                    .ok()?;
                (!text.is_empty()).then_some(text)
            })
            .await;
            if !error.contains("404") || !error.contains("no-such-bundle") {
                return Err(format!("the page's refusal does not show the server's error: {error}"));
            }
            Ok(())
        }
        .await;
        let _ = client.close().await;
        outcome
    });

    stack.shutdown().unwrap();
    result.unwrap();
}
