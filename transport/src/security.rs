//! Locking a swarm's Zenoh sessions down: mutual TLS, user-password authentication, an
//! access-control list, and a cap on message size.
//!
//! The identity a peer proves is its certificate's common name (`robot-0`, `policy-server`,
//! ...); [`swarm_access_control`] writes the ACL that every process of a swarm loads: what
//! each identity may publish into the others' sessions. Zenoh enforces it where a message
//! *arrives* (ingress), so no process has to trust what another one sends: a robot accepts
//! actions from the policy server only, the policy server observations for `robot-k` from
//! `robot-k` only. User-password authentication identifies only the side that opens a link
//! (Zenoh's handshake authenticates the opener, not the acceptor), so in a mesh of peers it
//! is a gate on who may join, not a carrier of the ACL; the ACL needs TLS.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Largest Zenoh message a session accepts by default, in bytes: hcswarm's messages are a
/// few hundred bytes to a few tens of KiB (a 1000-robot simulator state); Zenoh's own default
/// is 1 GiB, which lets one peer make another buffer a gigabyte.
pub const MAX_MESSAGE_BYTES: usize = 1 << 20;

/// The common name of the policy server's certificate.
pub const POLICY_SERVER: &str = "policy-server";
/// The common name of the simulator node's certificate.
pub const SIM_NODE: &str = "sim-node";
/// The common name of the motion-capture bridge's certificate (also the E-puck2 emulator,
/// which stands in for one).
pub const CAPTURE_BRIDGE: &str = "capture-bridge";
/// The common name of a Zenoh router's certificate.
pub const ROUTER: &str = "router";
/// The common name of a certificate that may listen to the swarm and publish nothing.
pub const OBSERVER: &str = "observer";

/// A process's TLS identity: PEM files of the swarm's certificate authority, this process's
/// certificate (its common name is its identity) and the certificate's private key.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct TlsIdentity {
    pub ca: PathBuf,
    pub certificate: PathBuf,
    pub private_key: PathBuf,
}

impl TlsIdentity {
    /// The identity `name` in a directory written by [`crate::pki::write_swarm_pki`]:
    /// `ca.pem`, `<name>.pem`, `<name>.key`.
    pub fn in_dir(dir: &Path, name: &str) -> Self {
        Self {
            ca: dir.join("ca.pem"),
            certificate: dir.join(format!("{name}.pem")),
            private_key: dir.join(format!("{name}.key")),
        }
    }
}

/// User-password credentials this session presents when it opens a link.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct UserCredentials {
    pub user: String,
    /// A file holding the password (its first line), so it stays out of argv and logs.
    pub password_file: PathBuf,
}

/// How a session proves who it is, whom it lets in and what they may send it. The default
/// is an open session (plain TCP, no ACL) with the message-size cap.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ZenohSecurity {
    /// Mutual TLS: only peers with a certificate of the same authority connect. Every
    /// endpoint must then be `tls/...`.
    #[serde(default)]
    pub tls: Option<TlsIdentity>,
    /// Credentials presented on the links this session opens.
    #[serde(default)]
    pub user: Option<UserCredentials>,
    /// `user:password` lines: who may open a link to this session. Without it, links opened
    /// to this session need no password.
    #[serde(default)]
    pub users_file: Option<PathBuf>,
    /// A JSON5 file holding Zenoh's `access_control` object (see [`swarm_access_control`]).
    #[serde(default)]
    pub access_control: Option<PathBuf>,
    /// Largest message accepted, in bytes; [`MAX_MESSAGE_BYTES`] when absent.
    #[serde(default)]
    pub max_message_bytes: Option<usize>,
}

/// A security setting that cannot work.
#[derive(Debug, thiserror::Error)]
pub enum SecurityError {
    #[error(
        "endpoint {0:?} is not TLS: with a TLS identity every endpoint must be tls/..., or peers could join around the authentication"
    )]
    PlainEndpoint(String),
    #[error("endpoint {0:?} is TLS but no TLS identity is given (--zenoh-tls-dir)")]
    TlsWithoutIdentity(String),
    #[error("an access-control list needs a TLS identity: it names peers by their certificate")]
    AclWithoutTls,
    #[error("reading {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {why}")]
    Invalid { path: PathBuf, why: String },
}

fn read(path: &Path) -> Result<String, SecurityError> {
    std::fs::read_to_string(path).map_err(|source| SecurityError::Read {
        path: path.to_owned(),
        source,
    })
}

fn path_str(path: &Path) -> Result<String, SecurityError> {
    // Zenoh reads these files when the session opens; fail here, naming the file, instead.
    std::fs::metadata(path).map_err(|source| SecurityError::Read {
        path: path.to_owned(),
        source,
    })?;
    Ok(path.to_string_lossy().into_owned())
}

impl ZenohSecurity {
    /// Checks the endpoints against this setting and writes it into `config`.
    pub fn apply(
        &self,
        endpoints: &[&String],
        config: &mut zenoh::Config,
    ) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
        for endpoint in endpoints {
            let tls = endpoint.starts_with("tls/");
            match (&self.tls, tls) {
                (Some(_), false) => {
                    return Err(SecurityError::PlainEndpoint((*endpoint).clone()).into());
                }
                (None, true) => {
                    return Err(SecurityError::TlsWithoutIdentity((*endpoint).clone()).into());
                }
                _ => {}
            }
        }
        let max = self.max_message_bytes.unwrap_or(MAX_MESSAGE_BYTES);
        config.insert_json5("transport/link/rx/max_message_size", &max.to_string())?;
        if let Some(tls) = &self.tls {
            let set = |config: &mut zenoh::Config, key: &str, path: &Path| {
                config.insert_json5(
                    &format!("transport/link/tls/{key}"),
                    &serde_json::to_string(&path_str(path)?)?,
                )
            };
            set(config, "root_ca_certificate", &tls.ca)?;
            set(config, "listen_certificate", &tls.certificate)?;
            set(config, "listen_private_key", &tls.private_key)?;
            set(config, "connect_certificate", &tls.certificate)?;
            set(config, "connect_private_key", &tls.private_key)?;
            config.insert_json5("transport/link/tls/enable_mtls", "true")?;
            // Peers learn each other's addresses by gossip (container and DHCP addresses no
            // certificate names), so the name a peer is reached at is not checked: who it is
            // comes from its certificate's common name, and the ACL decides what it may send.
            config.insert_json5("transport/link/tls/verify_name_on_connect", "false")?;
            // A certificate past its validity closes the link, not only future handshakes.
            config.insert_json5("transport/link/tls/close_link_on_expiration", "true")?;
        }
        if let Some(user) = &self.user {
            let password = read(&user.password_file)?;
            let password = password.lines().next().unwrap_or("").to_owned();
            if password.is_empty() {
                return Err((SecurityError::Invalid {
                    path: user.password_file.clone(),
                    why: "the password file is empty".into(),
                })
                .into());
            }
            config.insert_json5(
                "transport/auth/usrpwd/user",
                &serde_json::to_string(&user.user)?,
            )?;
            config.insert_json5(
                "transport/auth/usrpwd/password",
                &serde_json::to_string(&password)?,
            )?;
        }
        if let Some(users) = &self.users_file {
            config.insert_json5(
                "transport/auth/usrpwd/dictionary_file",
                &serde_json::to_string(&path_str(users)?)?,
            )?;
        }
        if let Some(acl) = &self.access_control {
            if self.tls.is_none() {
                return Err(SecurityError::AclWithoutTls.into());
            }
            let text = read(acl)?;
            config
                .insert_json5("access_control", &text)
                .map_err(|e| SecurityError::Invalid {
                    path: acl.clone(),
                    why: format!("not a Zenoh access_control object: {e}"),
                })?;
        }
        Ok(())
    }
}

/// The ACL rule that lets the policy servers' failover tokens through.
const FAILOVER_TOKENS: &str = "policy-servers-tokens";

/// The access-control list of swarm `swarm` with robots `robots`, as Zenoh's
/// `access_control` object (JSON, which JSON5 reads). Everything not allowed is denied.
///
/// Every identity below may declare subscriptions and liveliness subscriptions on
/// `hcswarm/<swarm>/**` and send anything there; what a session accepts from each peer
/// (ingress puts) is:
///
/// | identity | may publish |
/// |---|---|
/// | `robot-k` | `robot/robot-k/{obs,wheels,status}` |
/// | [`POLICY_SERVER`] | `robot/*/action` |
/// | [`SIM_NODE`] | `robot/*/percept`, `sim/**` |
/// | [`CAPTURE_BRIDGE`] | `mocap/*/pose` |
/// | [`ROUTER`] | everything of the swarm (it relays what its own copy of this list let in) |
/// | [`OBSERVER`] | nothing |
///
/// Liveliness tokens are the policy servers' failover (`policy-server/<start>-<name>`): only
/// [`POLICY_SERVER`] and [`ROUTER`] may declare them, to and from each other, so no other
/// member can pose as an earlier server and make every real one stand by.
pub fn swarm_access_control(
    swarm: &str,
    robots: &[String],
) -> Result<serde_json::Value, hcswarm_core::InvalidChunk> {
    use hcswarm_core::{RobotTopic, SwarmKeys};
    use serde_json::json;
    let keys = SwarmKeys::new(swarm)?;
    let root = format!("{}/{}", hcswarm_core::keys::KEY_ROOT, swarm);
    let services = [POLICY_SERVER, SIM_NODE, CAPTURE_BRIDGE, ROUTER, OBSERVER];
    let mut subjects = Vec::new();
    let mut rules = vec![
        json!({
            "id": "members-listen",
            "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
            "flows": ["ingress", "egress"],
            "permission": "allow",
            "key_exprs": [format!("{root}/**")],
        }),
        json!({
            "id": "members-send",
            "messages": ["put"],
            "flows": ["egress"],
            "permission": "allow",
            "key_exprs": [format!("{root}/**")],
        }),
        json!({
            "id": FAILOVER_TOKENS,
            "messages": ["liveliness_token"],
            "flows": ["ingress", "egress"],
            "permission": "allow",
            "key_exprs": [format!("{}/*", keys.policy_servers())],
        }),
    ];
    let mut policies = Vec::new();
    let mut member = |id: &str, puts: Vec<String>, subjects: &mut Vec<serde_json::Value>| {
        subjects.push(json!({ "id": id, "cert_common_names": [id] }));
        let mut own = vec!["members-listen".to_owned(), "members-send".to_owned()];
        if id == POLICY_SERVER || id == ROUTER {
            own.push(FAILOVER_TOKENS.to_owned());
        }
        if !puts.is_empty() {
            let rule = format!("{id}-publishes");
            rules.push(json!({
                "id": rule,
                "messages": ["put"],
                "flows": ["ingress"],
                "permission": "allow",
                "key_exprs": puts,
            }));
            own.push(rule);
        }
        policies.push(json!({ "id": id, "rules": own, "subjects": [id] }));
    };
    for robot in robots {
        hcswarm_core::check_chunk("robot id", robot)?;
        if services.contains(&robot.as_str()) {
            return Err(hcswarm_core::InvalidChunk {
                what: "robot id (it is the name of a service identity)",
                value: robot.clone(),
            });
        }
        let puts = [RobotTopic::Obs, RobotTopic::Wheels, RobotTopic::Status]
            .into_iter()
            .map(|topic| keys.robot(robot, topic))
            .collect::<Result<Vec<_>, _>>()?;
        member(robot, puts, &mut subjects);
    }
    member(
        POLICY_SERVER,
        vec![keys.all_robots(RobotTopic::Action)],
        &mut subjects,
    );
    member(
        SIM_NODE,
        vec![
            keys.all_robots(RobotTopic::Percept),
            format!("{root}/sim/**"),
        ],
        &mut subjects,
    );
    member(CAPTURE_BRIDGE, vec![keys.all_mocap_poses()], &mut subjects);
    member(ROUTER, vec![format!("{root}/**")], &mut subjects);
    member(OBSERVER, vec![], &mut subjects);
    Ok(json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }))
}

/// A Zenoh router's configuration (for `zenohd -c`) locked down like hcswarm's sessions:
/// listening on `listen`, mutual TLS with the certificates in `pki_dir` (`ca.pem`,
/// `router.pem`, `router.key`, as the router's host sees them), the ACL `access_control`
/// inline, the message-size cap, no multicast scouting.
pub fn router_config(
    pki_dir: &str,
    listen: &str,
    access_control: serde_json::Value,
) -> serde_json::Value {
    let file = |name: &str| format!("{}/{name}", pki_dir.trim_end_matches('/'));
    serde_json::json!({
        "mode": "router",
        "listen": { "endpoints": [listen] },
        "scouting": { "multicast": { "enabled": false } },
        "transport": { "link": {
            "tls": {
                "root_ca_certificate": file("ca.pem"),
                "listen_certificate": file("router.pem"),
                "listen_private_key": file("router.key"),
                "connect_certificate": file("router.pem"),
                "connect_private_key": file("router.key"),
                "enable_mtls": true,
                "verify_name_on_connect": false,
                "close_link_on_expiration": true,
            },
            "rx": { "max_message_size": MAX_MESSAGE_BYTES },
        }},
        "access_control": access_control,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn apply(security: &ZenohSecurity, endpoint: &str) -> String {
        let endpoint = endpoint.to_owned();
        let mut config = zenoh::Config::default();
        match security.apply(&[&endpoint], &mut config) {
            Ok(()) => "ok".into(),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn endpoints_must_match_the_tls_setting_and_an_acl_needs_tls() {
        let dir = tempfile::tempdir().unwrap();
        crate::pki::write_swarm_pki(dir.path(), &["robot-0".into()], &["localhost".into()], 1)
            .unwrap();
        let tls = ZenohSecurity {
            tls: Some(TlsIdentity::in_dir(dir.path(), "robot-0")),
            ..ZenohSecurity::default()
        };
        assert_eq!(apply(&tls, "tls/127.0.0.1:7447"), "ok");
        assert!(apply(&tls, "tcp/127.0.0.1:7447").contains("is not TLS"));
        assert!(apply(&ZenohSecurity::default(), "tls/127.0.0.1:7447").contains("no TLS identity"));
        let missing = ZenohSecurity {
            tls: Some(TlsIdentity::in_dir(dir.path(), "robot-9")),
            ..ZenohSecurity::default()
        };
        assert!(apply(&missing, "tls/127.0.0.1:7447").contains("robot-9.pem"));
        let acl_only = ZenohSecurity {
            access_control: Some(dir.path().join("acl.json5")),
            ..ZenohSecurity::default()
        };
        assert!(apply(&acl_only, "tcp/127.0.0.1:7447").contains("needs a TLS identity"));
    }

    #[test]
    fn the_swarm_acl_is_a_zenoh_access_control_object_and_names_are_checked() {
        let acl = swarm_access_control("lab", &["robot-0".into(), "robot-1".into()]).unwrap();
        let mut config = zenoh::Config::default();
        config
            .insert_json5("access_control", &acl.to_string())
            .unwrap();
        let subjects = acl["subjects"].as_array().unwrap();
        assert_eq!(subjects.len(), 2 + 5);
        assert!(swarm_access_control("lab", &[POLICY_SERVER.into()]).is_err());
        assert!(swarm_access_control("lab", &["robot/0".into()]).is_err());
        assert!(swarm_access_control("a*b", &[]).is_err());
    }

    #[test]
    fn an_empty_password_file_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("pw");
        std::fs::write(&file, "\n").unwrap();
        let user = ZenohSecurity {
            user: Some(UserCredentials {
                user: "robot-0".into(),
                password_file: file,
            }),
            ..ZenohSecurity::default()
        };
        assert!(apply(&user, "tcp/127.0.0.1:7447").contains("empty"));
    }
}
