//! Failover between a swarm's policy servers, on Zenoh liveliness.
//!
//! Each server that takes part declares the token
//! `hcswarm/<swarm>/policy-server/<start>-<name>` (`start`: its start time, nanoseconds,
//! 20 digits) and follows every such token with history. The server whose token sorts first
//! (the longest-running, by name between equal starts) answers; every other stands by hot.
//! A server decides one second after it joins ([`SETTLE`], while its links come up).
//! When the answering server's session ends (shut down, killed: its links close) its token
//! goes, the next in order takes over and sends the answers it holds for the ticks the
//! dead one left; a server that comes back starts later, so it stands by.

use crate::service::{Inbox, ServiceShared};
use hcswarm_core::SwarmKeys;
use std::collections::BTreeSet;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use zenoh::sample::SampleKind;

/// How long a server listens for the others' tokens before it decides whether it serves.
pub const SETTLE: std::time::Duration = std::time::Duration::from_secs(1);

/// Serves when first among the alive, and wakes the worker on a change.
fn decide(me: &str, alive: &BTreeSet<String>, shared: &ServiceShared, inbox: &Inbox) {
    let first = alive.first().is_some_and(|m| m == me);
    if shared.serving.swap(first, Ordering::AcqRel) != first {
        if first {
            tracing::warn!("policy server {me}: the one serving is gone; taking over");
        } else {
            tracing::info!(
                "policy server {me}: {} serves; standing by",
                alive.first().map_or("", |m| m)
            );
        }
        inbox.wake();
    }
}

/// The member a token names, `<start>-<name>` under `root`: 20 digits, `-`, a key chunk.
/// Anything else (a wildcard, another layout) is no server's token and is ignored.
fn member_of<'k>(key: &'k str, root: &str) -> Option<&'k str> {
    let member = key.strip_prefix(root)?.strip_prefix('/')?;
    let (start, name) = member.split_at_checked(20)?;
    let name = name.strip_prefix('-')?;
    (start.bytes().all(|b| b.is_ascii_digit())
        && hcswarm_core::check_chunk("failover name", name).is_ok())
    .then_some(member)
}

/// This server's token and its view of the others'; dropped with the server.
pub(crate) struct Membership {
    _token: zenoh::liveliness::LivelinessToken,
    _members: zenoh::pubsub::Subscriber<()>,
}

/// Declares this server's token and follows the swarm's, setting `shared.serving`.
pub(crate) async fn join(
    session: &zenoh::Session,
    keys: &SwarmKeys,
    name: &str,
    shared: Arc<ServiceShared>,
    inbox: Arc<Inbox>,
) -> zenoh::Result<Membership> {
    hcswarm_core::check_chunk("failover name", name).map_err(|e| e.to_string())?;
    let root = keys.policy_servers();
    let me = format!("{:020}-{name}", hcswarm_transport::now_ns());
    let alive = Arc::new(Mutex::new(BTreeSet::from([me.clone()])));
    // Until the links to the other servers are up, nobody is known: decide after SETTLE.
    let settled = Arc::new(AtomicBool::new(false));
    let members = session
        .liveliness()
        .declare_subscriber(format!("{root}/*"))
        .history(true)
        .callback({
            let (me, shared, alive, settled, root) = (
                me.clone(),
                shared.clone(),
                alive.clone(),
                settled.clone(),
                root.clone(),
            );
            move |sample| {
                let Some(member) = member_of(sample.key_expr().as_str(), &root) else {
                    tracing::warn!(
                        "policy server {me}: ignoring the liveliness token {}, not a server's",
                        sample.key_expr()
                    );
                    return;
                };
                let mut alive = alive.lock().unwrap_or_else(|e| e.into_inner());
                match sample.kind() {
                    SampleKind::Put => alive.insert(member.to_owned()),
                    SampleKind::Delete => alive.remove(member),
                };
                alive.insert(me.clone());
                if settled.load(Ordering::Acquire) {
                    decide(&me, &alive, &shared, &inbox);
                }
            }
        })
        .await?;
    let token = session
        .liveliness()
        .declare_token(format!("{root}/{me}"))
        .await?;
    tokio::time::sleep(SETTLE).await;
    {
        let alive = alive.lock().unwrap_or_else(|e| e.into_inner());
        settled.store(true, Ordering::Release);
        let first = alive.first().is_some_and(|m| *m == me);
        shared.serving.store(first, Ordering::Release);
        tracing::info!(
            "policy server {me}: {}",
            if first {
                "no earlier policy server is alive; serving".to_owned()
            } else {
                format!("{} serves; standing by", alive.first().map_or("", |m| m))
            }
        );
    }
    Ok(Membership {
        _token: token,
        _members: members,
    })
}

#[cfg(test)]
mod tests {
    use super::member_of;

    #[test]
    fn only_a_servers_token_names_a_member() {
        let root = "hcswarm/lab/policy-server";
        let ok = "hcswarm/lab/policy-server/00000000000000000042-b";
        assert_eq!(member_of(ok, root), Some("00000000000000000042-b"));
        for bad in [
            "hcswarm/lab/policy-server/*",
            "hcswarm/lab/policy-server/**",
            "hcswarm/lab/**",
            "hcswarm/lab/policy-server/0000000000000000004-b",
            "hcswarm/lab/policy-server/0000000000000000004x-b",
            "hcswarm/lab/policy-server/00000000000000000042-",
            "hcswarm/lab/policy-server/00000000000000000042-*",
            "hcswarm/lab/policy-server/00000000000000000042-b/c",
            "hcswarm/other/policy-server/00000000000000000042-b",
        ] {
            assert_eq!(member_of(bad, root), None, "{bad}");
        }
    }
}
