//! The swarm over real network hops: three Linux network namespaces made by the test, joined
//! by veth pairs through a Zenoh router (`hcswarm zenoh-router`) in the first; the policy
//! server in the second; the simulator node and three robots' runtimes (one process) in the
//! third, every process a Zenoh client of the router. The task completes without a
//! collision; cutting the policy server's link stops every robot within a tick and its
//! action deadline, and restoring it resumes them. The second test does the same with 20 ms
//! delay and 1 % loss each way on that link: `tc netem` where the kernel has it; where it
//! has not (this development host), 1 % of the link's packets dropped by nftables at each
//! veth end, and the 20 ms each way added by a relay in the server's namespace that holds
//! every byte 20 ms before it goes on to the veth (the server and the ping's echo connect
//! through it).
//!
//! Needs root (CI runs as root); skips, saying so, otherwise. The namespaces are deleted
//! even when the test fails.

mod support;

use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant, SystemTime};
use support::{Proc, first_episode};

fn ip(args: &[&str]) -> bool {
    Command::new("ip")
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// The namespaces and their links; deleted on drop, pass or fail.
struct Net {
    prefix: String,
}

impl Net {
    fn ns(&self, which: &str) -> String {
        format!("{}{which}", self.prefix)
    }

    /// Router `r` 10.201.1.1 -- server `s` 10.201.1.2; router 10.201.2.1 -- robots `b` 10.201.2.2.
    fn build(tag: char) -> Option<Self> {
        let net = Net {
            prefix: format!("hcs{}{tag}", std::process::id() % 100_000),
        };
        if !ip(&["netns", "add", &net.ns("r")]) {
            return None;
        }
        for n in ["s", "b"] {
            assert!(ip(&["netns", "add", &net.ns(n)]), "ip netns add");
        }
        for n in ["r", "s", "b"] {
            assert!(ip(&["-n", &net.ns(n), "link", "set", "lo", "up"]));
        }
        for (other, subnet) in [("s", 1), ("b", 2)] {
            let (near, far) = (net.link("r", other), net.link(other, "r"));
            assert!(
                ip(&[
                    "link",
                    "add",
                    &near,
                    "netns",
                    &net.ns("r"),
                    "type",
                    "veth",
                    "peer",
                    "name",
                    &far,
                    "netns",
                    &net.ns(other)
                ]),
                "ip link add veth"
            );
            for (ns, dev, host) in [("r", &near, 1), (other, &far, 2)] {
                let addr = format!("10.201.{subnet}.{host}/24");
                assert!(ip(&["-n", &net.ns(ns), "addr", "add", &addr, "dev", dev]));
                assert!(ip(&["-n", &net.ns(ns), "link", "set", dev, "up"]));
            }
        }
        Some(net)
    }

    /// The veth end in `from` that leads to `to`.
    fn link(&self, from: &str, to: &str) -> String {
        format!("{}{from}{to}", self.prefix)
    }

    fn set_server_link(&self, up: bool) {
        let state = if up { "up" } else { "down" };
        assert!(ip(&[
            "-n",
            &self.ns("r"),
            "link",
            "set",
            &self.link("r", "s"),
            state
        ]));
    }

    /// 20 ms delay and 1 % loss each way on the server's link by `tc netem`; false where
    /// the kernel has no netem.
    fn netem_server_link(&self) -> bool {
        [("r", "s"), ("s", "r")].iter().all(|(a, b)| {
            Command::new("ip")
                .args(["netns", "exec", &self.ns(a), "tc", "qdisc", "add", "dev"])
                .arg(self.link(a, b))
                .args(["root", "netem", "delay", "20ms", "loss", "1%"])
                .stderr(Stdio::null())
                .status()
                .is_ok_and(|s| s.success())
        })
    }

    /// 1 % of the packets arriving at each end of the server's link dropped by nftables
    /// (a netdev ingress chain); false without `nft` or nf_tables.
    fn drop_on_server_link(&self) -> bool {
        [("r", "s"), ("s", "r")].iter().all(|(a, b)| {
            let table = format!(
                "table netdev impair {{\n chain lossy {{\n  type filter hook ingress device {} priority 0;\n  numgen random mod 100 < 1 counter drop\n }}\n}}\n",
                self.link(a, b)
            );
            let Ok(mut nft) = Command::new("ip")
                .args(["netns", "exec", &self.ns(a), "nft", "-f", "-"])
                .stdin(Stdio::piped())
                .stderr(Stdio::null())
                .spawn()
            else {
                return false;
            };
            let written = std::io::Write::write_all(&mut nft.stdin.take().unwrap(), table.as_bytes());
            nft.wait().is_ok_and(|s| s.success()) && written.is_ok()
        })
    }

    /// The packets nftables dropped on the server's link, both ends.
    fn dropped_on_server_link(&self) -> u64 {
        [("r", "s"), ("s", "r")]
            .iter()
            .map(|(a, _)| {
                let out = Command::new("ip")
                    .args(["netns", "exec", &self.ns(a), "nft", "list", "table"])
                    .args(["netdev", "impair"])
                    .output()
                    .unwrap();
                let text = String::from_utf8_lossy(&out.stdout);
                let at = text.find("packets ").expect("the drop counter") + "packets ".len();
                text[at..]
                    .split_whitespace()
                    .next()
                    .unwrap()
                    .parse::<u64>()
                    .unwrap()
            })
            .sum()
    }
}

impl Drop for Net {
    fn drop(&mut self) {
        for n in ["r", "s", "b"] {
            // Deleting a namespace deletes its veth ends, and their peers with them.
            let _ = Command::new("ip")
                .args(["netns", "del", &self.ns(n)])
                .status();
        }
    }
}

/// `hcswarm ARGS` in namespace `ns`.
fn in_namespace(ns: &str, args: &[&str]) -> Proc {
    let mut command = Command::new("ip");
    command
        .args(["netns", "exec", ns, env!("CARGO_BIN_EXE_hcswarm")])
        .args(args)
        .env("NO_COLOR", "1");
    Proc::start(command)
}

/// Seconds since midnight UTC of a log line's leading RFC 3339 stamp.
fn stamp_of_day(line: &str) -> Option<f64> {
    let time = line.split('T').nth(1)?.split('Z').next()?;
    let mut parts = time.split(':');
    let (h, m, s) = (parts.next()?, parts.next()?, parts.next()?);
    Some(h.parse::<f64>().ok()? * 3600.0 + m.parse::<f64>().ok()? * 60.0 + s.parse::<f64>().ok()?)
}

fn now_of_day() -> f64 {
    let since = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .unwrap();
    since.as_secs_f64() % 86_400.0
}

const ROBOTS: [&str; 3] = ["robot-0", "robot-1", "robot-2"];

/// This test binary again, in a namespace, as the raw Zenoh ping or echo (`ROLE_ENV`).
const ROLE_ENV: &str = "HCSWARM_NETNS_ROLE";
const PINGS: usize = 200;

/// The raw baseline: a Zenoh client that echoes every ping (`echo ROUTER`), or one that
/// sends `PINGS` pings of an observation's size at 50 Hz and prints the round trips'
/// p50 and p99 (`ping ROUTER`), with the runtime's publisher settings (express, drop).
#[test]
fn zenoh_ping_child() {
    use zenoh::Wait;
    let Ok(role) = std::env::var(ROLE_ENV) else {
        return;
    };
    let (role, router) = role.split_once(' ').unwrap();
    let mut zenoh = hcswarm_transport::ZenohEndpoints::new(&[], &[router.to_owned()]);
    zenoh.mode = hcswarm_transport::SessionMode::Client;
    let session = hcswarm_transport::open_session(&zenoh).unwrap();
    let publisher = |key: &str| {
        session
            .declare_publisher(key.to_owned())
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .express(true)
            .wait()
            .unwrap()
    };
    if role == "echo" {
        let pong = publisher("hcswarm/nnping/pong");
        let _echo = session
            .declare_subscriber("hcswarm/nnping/ping")
            .callback(move |s| {
                let _ = pong.put(s.payload().clone()).wait();
            })
            .wait()
            .unwrap();
        println!("echoing");
        // Echoes until the test is done with it and kills it (two minutes at most).
        std::thread::sleep(Duration::from_secs(120));
        return;
    }
    let (tx, rx) = mpsc::channel();
    let _pongs = session
        .declare_subscriber("hcswarm/nnping/pong")
        .callback(move |s| {
            let _ = tx.send(s.payload().to_bytes().to_vec());
        })
        .wait()
        .unwrap();
    let ping = publisher("hcswarm/nnping/ping");
    // A client puts only where the router told it a subscription is: until the echo's has
    // come, every ping would be lost and cost its 500 ms wait.
    assert!(
        hcswarm_transport::loopback::wait_matching(&ping, Duration::from_secs(30)),
        "the echo's subscription never reached the pinger"
    );
    let mut rtts = Vec::new();
    let mut payload = vec![0u8; 300];
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut sent_count = 0u64;
    while rtts.len() < PINGS && Instant::now() < deadline {
        sent_count += 1;
        payload[..8].copy_from_slice(&sent_count.to_le_bytes());
        let sent = Instant::now();
        ping.put(payload.clone()).wait().unwrap();
        while let Ok(back) = rx.recv_timeout(Duration::from_millis(500)) {
            if back[..8] == payload[..8] {
                rtts.push(sent.elapsed().as_secs_f64() * 1000.0);
                break;
            }
        }
        // Pacing: 50 Hz, a robot's observation rate.
        std::thread::sleep(Duration::from_millis(20));
    }
    rtts.sort_by(f64::total_cmp);
    let q = |p: f64| rtts[((rtts.len() - 1) as f64 * p) as usize];
    println!(
        "PING {} p50 {:.2} ms p99 {:.2} ms",
        rtts.len(),
        q(0.5),
        q(0.99)
    );
}

/// The relay that delays the server's link where there is no netem (`relay LISTEN TARGET`):
/// every connection to LISTEN is joined to TARGET, and every chunk read either way is
/// written on 20 ms after it was read, in order.
#[test]
fn delay_relay_child() {
    use std::io::{Read, Write};
    use std::net::{TcpListener, TcpStream};
    let Ok(role) = std::env::var(RELAY_ENV) else {
        return;
    };
    let (listen, target) = role.split_once(' ').unwrap();
    let listener = TcpListener::bind(listen).unwrap();
    println!("relaying");
    let pipe = |mut from: TcpStream, mut to: TcpStream| {
        let (tx, rx) = mpsc::channel::<(Instant, Vec<u8>)>();
        std::thread::spawn(move || {
            let mut buffer = vec![0u8; 64 * 1024];
            while let Ok(n @ 1..) = from.read(&mut buffer) {
                if tx
                    .send((Instant::now() + RELAY_DELAY, buffer[..n].to_vec()))
                    .is_err()
                {
                    break;
                }
            }
        });
        std::thread::spawn(move || {
            for (due, bytes) in rx {
                std::thread::sleep(due.saturating_duration_since(Instant::now()));
                if to.write_all(&bytes).is_err() {
                    break;
                }
            }
            let _ = to.shutdown(std::net::Shutdown::Write);
        });
    };
    for near in listener.incoming() {
        let Ok(near) = near else { continue };
        let Ok(far) = TcpStream::connect(target) else {
            continue;
        };
        for stream in [&near, &far] {
            stream.set_nodelay(true).unwrap();
        }
        pipe(near.try_clone().unwrap(), far.try_clone().unwrap());
        pipe(far, near);
    }
}

const RELAY_ENV: &str = "HCSWARM_NETNS_RELAY";
const RELAY_DELAY: Duration = Duration::from_millis(20);

/// Runs this test binary's ping child in namespace `ns`.
fn raw_child(ns: &str, role: &str) -> Proc {
    test_child(ns, "zenoh_ping_child", ROLE_ENV, role)
}

/// Runs this test binary's `test` alone in namespace `ns`, with `env` set to `role`.
fn test_child(ns: &str, test: &str, env: &str, role: &str) -> Proc {
    let mut command = Command::new("ip");
    command
        .args(["netns", "exec", ns])
        .arg(std::env::current_exe().unwrap())
        .args(["--exact", test, "--nocapture", "--test-threads", "1"])
        .env(env, role);
    Proc::start(command)
}

/// The value after `what` in `line`, a number of milliseconds.
fn ms_after(line: &str, what: &str) -> f64 {
    let at = line
        .find(what)
        .unwrap_or_else(|| panic!("no {what:?} in {line}"))
        + what.len();
    line[at..]
        .split_whitespace()
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

fn swarm_over_namespaces(impaired: bool) {
    if not_root() {
        eprintln!("skipped: network namespaces need root (CI runs as root)");
        return;
    }
    let Some(net) = Net::build(if impaired { 'i' } else { 'c' }) else {
        eprintln!("skipped: this host cannot make network namespaces (ip netns add failed)");
        return;
    };
    // With 20 ms each way the policy's round trip is about 42 ms: 80 ms leaves it room and
    // stays under the 100 ms control period, so a robot that gives up on an action still
    // sends its stop within the node's tick.
    let deadline_ms = if impaired { "80" } else { "50" };
    // Where the server's side reaches the router: directly, or through the delaying relay.
    let mut server_router = "tcp/10.201.1.1:7447";
    let mut relay = None;
    let mut impairment = "";
    if impaired {
        if net.netem_server_link() {
            impairment = "tc netem";
        } else if net.drop_on_server_link() {
            let mut child = test_child(
                &net.ns("s"),
                "delay_relay_child",
                RELAY_ENV,
                "127.0.0.1:7448 10.201.1.1:7447",
            );
            child.wait_until("the relay", 30, |l| {
                l.iter().any(|l| l.contains("relaying"))
            });
            relay = Some(child);
            server_router = "tcp/127.0.0.1:7448";
            impairment = "nftables loss and a delaying relay (no netem in this kernel)";
        } else {
            eprintln!(
                "skipped: this kernel has no netem (sch_netem) and nftables is missing (apt-get install nftables)"
            );
            return;
        }
    }
    let bundle = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../models/mappo-navigation-3/3"
    );
    let repository = tempfile::tempdir().unwrap();
    let log = ["--log", "warn,hcswarm=info,hcswarm_runtime=info"];
    let client = |router: &'static str| -> [&'static str; 6] {
        [
            "--swarm",
            "nn",
            "--zenoh-mode",
            "client",
            "--connect",
            router,
        ]
    };
    // Fixed ports are safe here: each test's namespaces are its own (named by the process
    // and the test), so nothing else can take 7447 or the relay's 7448 in them.
    let mut router = in_namespace(
        &net.ns("r"),
        &["zenoh-router", "--listen", "tcp/0.0.0.0:7447"],
    );
    router.wait_until("the router", 30, |l| {
        l.iter().any(|l| l.contains("listening"))
    });
    let server_args: Vec<&str> = ["policy-server", "--bundle", bundle, "--token", "t"]
        .into_iter()
        .chain(["--admin", "127.0.0.1:0", "--repository"])
        .chain([repository.path().to_str().unwrap()])
        .chain(client(server_router))
        .chain(log)
        .collect();
    let mut server = in_namespace(&net.ns("s"), &server_args);
    server.wait_until("the server", 60, |l| {
        l.iter().any(|l| l.contains("serving"))
    });
    // The raw baseline over the same hops, in the same run: robots' side to server's side.
    let mut echo = raw_child(&net.ns("s"), &format!("echo {server_router}"));
    echo.wait_until("the echo", 30, |l| l.iter().any(|l| l.contains("echoing")));
    let mut ping = raw_child(&net.ns("b"), "ping tcp/10.201.2.1:7447");
    ping.wait_until("the pings", 90, |l| l.iter().any(|l| l.contains("PING ")));
    let raw = ping
        .seen
        .iter()
        .find(|l| l.contains("PING "))
        .unwrap()
        .clone();
    // The harness prints the test's name before its output on the same line.
    let raw = raw[raw.find("PING ").unwrap()..].to_owned();
    drop((echo, ping));
    let node_args: Vec<&str> = ["sim-node", "--real-time", "--seed", "1"]
        .into_iter()
        .chain(client("tcp/10.201.2.1:7447"))
        .chain(log)
        .collect();
    let node = in_namespace(&net.ns("b"), &node_args);
    let runtime_args: Vec<&str> = ["runtime", "--robots", "robot-0..2"]
        .into_iter()
        .chain(["--action-deadline-ms", deadline_ms])
        .chain(client("tcp/10.201.2.1:7447"))
        .chain(log)
        .collect();
    let mut runtimes = in_namespace(&net.ns("b"), &runtime_args);
    // Let the robots drive a while, then cut the policy server's link for 2 s. The window
    // under test: how long the robots stood in these 6 s is checked below (no process prints
    // when the robots first drive, so it also covers their start, as it always did).
    let started = now_of_day();
    std::thread::sleep(Duration::from_secs(6));
    let cut = now_of_day();
    net.set_server_link(false);
    // A robot's line `what` stamped at or after `since` (lost packets stop robots before).
    let seen_since = |lines: &[String], r: &str, what: &str, since: f64| {
        lines
            .iter()
            .find(|l| {
                l.contains(what)
                    && l.contains(&format!("robot={r}"))
                    && stamp_of_day(l).is_some_and(|t| t >= since)
            })
            .cloned()
    };
    runtimes.wait_until("every robot stopping", 10, |lines| {
        ROBOTS
            .iter()
            .all(|r| stopped_after(lines, r, cut).is_some())
    });
    // The outage under test.
    std::thread::sleep(Duration::from_secs(2));
    let restored = now_of_day();
    net.set_server_link(true);
    runtimes.wait_until("every robot running again", 30, |lines| {
        ROBOTS
            .iter()
            .all(|r| seen_since(lines, r, " running", restored).is_some())
    });
    let node_out = node.finish(180);
    runtimes.signal("-INT");
    let runtime_out = runtimes.finish(30);
    server.signal("-INT");
    router.signal("-INT");
    drop(relay);

    // Before the cut: on a clean link no robot stops; through 1 % loss over TCP a lost
    // segment holds the link until it is sent again (a few hundred ms), and the robots
    // waiting on it stop for those ticks, but they drive most of the time.
    for r in ROBOTS {
        let stopped = stopped_seconds(&runtime_out, r, started, cut);
        let most = if impaired {
            0.25 * (cut - started)
        } else {
            0.0
        };
        assert!(
            stopped <= most,
            "{r} stood {stopped:.2} s of the {:.1} s before the cut (at most {most:.2}):\n{}",
            cut - started,
            runtime_out.join("\n")
        );
        println!(
            "{r} stood {:.0} ms of the {:.1} s before the cut",
            stopped * 1000.0,
            cut - started
        );
    }
    // The first tick after the cut waits one action deadline: at most a control period
    // (100 ms) for that tick, its deadline, and 50 ms of logging and scheduling.
    let bound = 0.1 + deadline_ms.parse::<f64>().unwrap() / 1000.0 + 0.05;
    for r in ROBOTS {
        let after = stopped_after(&runtime_out, r, cut).unwrap();
        assert!(
            (0.0..=bound).contains(&after),
            "{r} stopped {after:.3} s after the cut (bound {bound} s):\n{}",
            runtime_out.join("\n")
        );
        println!("{r} stopped {:.0} ms after the cut", after * 1000.0);
    }
    let (row, cells) = first_episode(&node_out);
    assert_eq!(cells[3], "true", "completed: {row}");
    assert_eq!(cells[4], "0", "no collision: {row}");
    if impaired {
        let dropped = if impairment == "tc netem" {
            String::new()
        } else {
            format!(", {} packets dropped", net.dropped_on_server_link())
        };
        println!(
            "{row} (deadline {deadline_ms} ms, 20 ms delay and 1 % loss each way by {impairment}{dropped})"
        );
    } else {
        println!("{row} (deadline {deadline_ms} ms)");
    }
    // The policy's round trip through the router (observation out to action in, inference
    // included) against the raw ping-pong over the same hops.
    let robot0 = runtime_out
        .iter()
        .find(|l| l.starts_with("robot-0:"))
        .unwrap();
    let policy = &robot0[robot0.find("policy p50").unwrap()..];
    let (policy50, policy99) = (ms_after(policy, "p50 "), ms_after(policy, "p99 "));
    let (raw50, raw99) = (ms_after(&raw, "p50 "), ms_after(&raw, "p99 "));
    println!(
        "across the namespaces: policy round trip p50 {policy50:.2} ms, p99 {policy99:.2} ms; raw Zenoh ping-pong p50 {raw50:.2} ms, p99 {raw99:.2} ms; ratios {:.2}x, {:.2}x",
        policy50 / raw50,
        policy99 / raw99
    );
}

/// Seconds robot `r` stood stopped between `from` and `to` (seconds of the day), by its
/// `stopped:` and `running` lines.
/// How long after `cut` robot `r` stopped for want of actions: 0 when it already stood at
/// `cut` (a segment lost over the impaired link stopped it just before, and no action came
/// since), else the stamp of its first such stop after `cut`; `None` while it drives on.
fn stopped_after(lines: &[String], r: &str, cut: f64) -> Option<f64> {
    let mut standing = false;
    for line in lines.iter().filter(|l| l.contains(&format!("robot={r}"))) {
        let Some(at) = stamp_of_day(line) else {
            continue;
        };
        if at >= cut {
            if standing {
                return Some(0.0);
            }
            if line.contains("stopped: no action") {
                return Some(at - cut);
            }
        } else if line.contains("stopped:") {
            standing = true;
        } else if line.contains(" running") {
            standing = false;
        }
    }
    standing.then_some(0.0)
}

#[test]
fn a_robot_standing_at_the_cut_stopped_at_the_cut() {
    let line =
        |s: &str, what: &str| format!("2026-12-25T04:40:{s}Z WARN runtime: {what} robot=robot-1");
    let at = |s: f64| 4.0 * 3600.0 + 40.0 * 60.0 + s;
    let stop = "stopped: no action within 80 ms";
    let lines = [
        line("42.70", stop),
        line("42.77", "running"),
        line("47.71", stop),
    ];
    // Stopped by a lost segment at 47.71 and standing when the link is cut at 47.75.
    assert_eq!(stopped_after(&lines, "robot-1", at(47.75)), Some(0.0));
    // Driving when the link is cut at 47.70, stopped 10 ms later.
    let after = stopped_after(&lines, "robot-1", at(47.70)).unwrap();
    assert!((after - 0.01).abs() < 1e-6, "{after}");
    // Driving since 42.77 and not stopped since.
    assert_eq!(stopped_after(&lines[..2], "robot-1", at(45.0)), None);
    assert_eq!(stopped_after(&lines, "robot-0", at(45.0)), None);
}

fn stopped_seconds(lines: &[String], r: &str, from: f64, to: f64) -> f64 {
    let mut since = None;
    let mut total = 0.0;
    for line in lines.iter().filter(|l| l.contains(&format!("robot={r}"))) {
        let Some(at) = stamp_of_day(line) else {
            continue;
        };
        if at >= to {
            break;
        }
        if line.contains("stopped:") && since.is_none() {
            since = Some(at.max(from));
        } else if line.contains(" running")
            && let Some(s) = since.take()
        {
            total += (at - s).max(0.0);
        }
    }
    total + since.map_or(0.0, |s| (to - s).max(0.0))
}

fn not_root() -> bool {
    // The effective uid, from the kernel's view of this process.
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("Uid:"))
                .and_then(|l| l.split_whitespace().nth(2).map(|u| u != "0"))
        })
        .unwrap_or(true)
}

#[test]
fn a_swarm_across_namespaces_stops_on_a_cut_link_and_resumes() {
    swarm_over_namespaces(false);
}

#[test]
fn a_swarm_across_namespaces_drives_with_delay_and_loss() {
    swarm_over_namespaces(true);
}
