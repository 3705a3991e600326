//! Zenoh session settings shared by hcswarm's processes.

use serde::{Deserialize, Serialize};

/// Where a Zenoh session listens and what it connects to.
///
/// Sessions run in peer mode with multicast scouting off, so they only ever talk to the
/// endpoints named here (and peers those introduce).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ZenohEndpoints {
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
    pub listen: Vec<String>,
    /// Endpoints to connect to.
    pub connect: Vec<String>,
}

/// A Zenoh configuration for `endpoints`.
pub fn zenoh_config(endpoints: &ZenohEndpoints) -> zenoh::Result<zenoh::Config> {
    let mut config = zenoh::Config::default();
    config.insert_json5("mode", "\"peer\"")?;
    config.insert_json5("scouting/multicast/enabled", "false")?;
    config.insert_json5(
        "listen/endpoints",
        &serde_json::to_string(&endpoints.listen)?,
    )?;
    config.insert_json5(
        "connect/endpoints",
        &serde_json::to_string(&endpoints.connect)?,
    )?;
    Ok(config)
}

/// A free TCP port on 127.0.0.1, for tests and examples that need a known Zenoh endpoint.
pub fn free_loopback_port() -> std::io::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}
