//! `hcswarm zenoh-pki`: a swarm's test certificate authority, its members' certificates and
//! its access-control list.

use anyhow::{Context, Result};
use clap::Args;
use hcswarm_transport::pki::write_swarm_pki;
use hcswarm_transport::security::{
    CAPTURE_BRIDGE, OBSERVER, POLICY_SERVER, ROUTER, SIM_NODE, router_config, swarm_access_control,
};
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct ZenohPkiArgs {
    /// Directory to write into; an authority already there issues the new certificates,
    /// and existing certificates are kept.
    #[arg(long, default_value = "zenoh-pki")]
    pub out: PathBuf,
    /// Swarm name, the second chunk of every key the ACL names.
    #[arg(long, default_value = "default")]
    pub swarm: String,
    /// Robots of the swarm, comma-separated (default: robot-0 .. robot-<agents - 1>).
    #[arg(long, value_delimiter = ',')]
    pub robots: Option<Vec<String>>,
    /// Number of robots when --robots is absent.
    #[arg(long, default_value_t = 3)]
    pub agents: usize,
    /// Host names and addresses written into every certificate (its subject alternative
    /// names), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "localhost,127.0.0.1")]
    pub host: Vec<String>,
    /// Where the router finds this directory, written into `router.json5` (a Zenoh router
    /// configuration for `zenohd -c`, with the ACL inline).
    #[arg(long, default_value = "/etc/zenoh/pki")]
    pub router_pki_path: String,
    /// The router's endpoint, written into `router.json5` (loopback by default; in a
    /// container, or to let other hosts in, name the interface, e.g. tls/0.0.0.0:7447).
    #[arg(long, default_value = "tls/127.0.0.1:7447")]
    pub router_listen: String,
    /// Days the certificates are valid.
    #[arg(long, default_value_t = 365)]
    pub days: u32,
}

pub fn run(args: ZenohPkiArgs) -> Result<()> {
    let robots = args
        .robots
        .unwrap_or_else(|| (0..args.agents).map(|i| format!("robot-{i}")).collect());
    let acl = swarm_access_control(&args.swarm, &robots)?;
    let identities: Vec<String> = robots
        .iter()
        .cloned()
        .chain(
            [POLICY_SERVER, SIM_NODE, CAPTURE_BRIDGE, ROUTER, OBSERVER]
                .into_iter()
                .map(str::to_owned),
        )
        .collect();
    let report = write_swarm_pki(&args.out, &identities, &args.host, args.days)?;
    let acl_path = args.out.join("acl.json5");
    std::fs::write(&acl_path, serde_json::to_string_pretty(&acl)?)
        .with_context(|| format!("writing {}", acl_path.display()))?;
    let router = router_config(&args.router_pki_path, &args.router_listen, acl);
    let router_path = args.out.join("router.json5");
    std::fs::write(&router_path, serde_json::to_string_pretty(&router)?)
        .with_context(|| format!("writing {}", router_path.display()))?;
    println!(
        "{}: {} authority; issued {} certificate(s), kept {}; ACL for {} robot(s) of swarm {:?} in {}",
        args.out.display(),
        if report.new_authority {
            "new"
        } else {
            "existing"
        },
        report.issued.len(),
        report.kept.len(),
        robots.len(),
        args.swarm,
        acl_path.display()
    );
    println!(
        "every process: --zenoh-tls-dir {dir} --zenoh-identity <its name> --zenoh-acl {acl} and tls/ endpoints",
        dir = args.out.display(),
        acl = acl_path.display()
    );
    println!(
        "keep {} secret: it issues certificates",
        args.out.join("ca.key").display()
    );
    Ok(())
}
