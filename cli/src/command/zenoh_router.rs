//! `hcswarm zenoh-router`: a Zenoh router (Zenoh's own routing, in this binary), so a swarm
//! spread over hosts or network segments needs nothing else installed.

use anyhow::Result;
use clap::Args;
use hcswarm_transport::{SessionMode, ZenohEndpoints, open_session};

#[derive(Args, Debug)]
pub struct ZenohRouterArgs {
    /// Endpoints to listen on: every host's clients and peers connect to one of them.
    #[arg(long, default_value = "tcp/0.0.0.0:7447")]
    pub listen: Vec<String>,
    /// Other routers to connect to (one router per site, linked to each other).
    #[arg(long)]
    pub connect: Vec<String>,
    #[command(flatten)]
    pub security: super::ZenohSecurityArgs,
}

pub fn run(args: ZenohRouterArgs) -> Result<()> {
    let mut zenoh = ZenohEndpoints::new(&args.listen, &args.connect);
    zenoh.mode = SessionMode::Router;
    zenoh.security = args.security.security();
    let session = open_session(&zenoh).map_err(|e| anyhow::anyhow!("starting the router: {e}"))?;
    println!(
        "zenoh router {} listening on {}",
        session.zid(),
        args.listen.join(", ")
    );
    let stop = super::stop_on_signals();
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    println!("shutting down");
    Ok(())
}
