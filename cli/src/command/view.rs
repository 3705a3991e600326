//! `hcswarm view`: the live view of a swarm in the browser, with model control.

use anyhow::{Context, Result};
use clap::Args;
use hcswarm_core::{SceneMsg, Task};
use hcswarm_sim::{Scene, TaskConfig};
use hcswarm_transport::open_session;
use hcswarm_view::{AdminLink, View, ViewConfig};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

#[derive(Args, Debug)]
pub struct ViewArgs {
    /// HTTP address the page is served on (port 0: a free one).
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub http: SocketAddr,
    /// The policy server's admin API, for the page's model panel (e.g. http://127.0.0.1:8000).
    #[arg(long)]
    pub admin_url: Option<String>,
    /// A file whose first line is the admin token: kept in this process, never sent to the
    /// page. Without it the page lists models but cannot activate them.
    #[arg(long, env = "HCSWARM_ADMIN_TOKEN_FILE", requires = "admin_url")]
    pub admin_token_file: Option<PathBuf>,
    /// The arena to draw until a simulator sends its own (real robots under a capture
    /// bridge have none): this task's arena and obstacles.
    #[arg(long)]
    pub task: Option<Task>,
    /// Robots in the team of --task (the arena's size depends on it).
    #[arg(long, default_value_t = 3)]
    pub agents: usize,
    #[command(flatten)]
    pub zenoh: super::ZenohArgs,
}

/// The first line of `path`, trimmed.
pub fn read_token(path: &Path) -> Result<String> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading the admin token from {}", path.display()))?;
    let token = text.lines().next().unwrap_or("").trim().to_owned();
    anyhow::ensure!(!token.is_empty(), "{} holds no token", path.display());
    Ok(token)
}

/// The scene of `config`'s task as the simulator would send it (no target region).
pub fn scene_of(config: &TaskConfig, robots: Vec<String>) -> SceneMsg {
    Scene::for_task(config, None).message(config, robots)
}

/// The view's admin link from the flags.
pub fn admin_link(url: Option<String>, token_file: Option<&Path>) -> Result<Option<AdminLink>> {
    let Some(url) = url else { return Ok(None) };
    let token = token_file.map(read_token).transpose()?;
    Ok(Some(AdminLink { url, token }))
}

pub fn run(args: ViewArgs) -> Result<()> {
    let mut config = ViewConfig::new(&args.zenoh.swarm);
    config.http = args.http;
    config.admin = admin_link(args.admin_url.clone(), args.admin_token_file.as_deref())?;
    if let Some(task) = args.task {
        let task = TaskConfig::new(task, args.agents);
        config.scene = Some(scene_of(&task, Vec::new()));
    }
    let session =
        open_session(&args.zenoh.endpoints()).map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let tokio = tokio::runtime::Runtime::new().context("starting the async runtime")?;
    tokio.block_on(async {
        let view = View::start(&session, config).await?;
        println!("{}", view.url());
        println!(
            "hcswarm view: swarm {:?}{} (SIGINT to stop)",
            args.zenoh.swarm,
            if args.admin_url.is_some() {
                ", model control through the policy server's admin API"
            } else {
                ""
            }
        );
        super::signalled().await;
        view.shutdown().await;
        anyhow::Ok(())
    })
}
