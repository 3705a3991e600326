//! What the process-level tests share: a child `hcswarm` (or any command) whose output
//! lines are collected on threads, so a test can wait for one; and the simulator node's
//! episode table.

#![allow(dead_code)] // each test file uses its own part

use std::io::BufRead;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// What a process prints, on a line of its own, for each Zenoh endpoint it listens on once
/// bound (`hcswarm policy-server`, `hcswarm zenoh-router`, `hcswarm sim-node`).
pub const ZENOH_LISTENING: &str = "zenoh listening on ";

/// A child process, its stdout and stderr lines collected (ANSI colours stripped); killed
/// on drop, so a failing test leaves nothing running.
pub struct Proc {
    child: std::process::Child,
    lines: mpsc::Receiver<String>,
    /// Every line read so far.
    pub seen: Vec<String>,
}

impl Proc {
    /// `hcswarm ARGS`.
    pub fn hcswarm(args: &[&str]) -> Self {
        let mut command = Command::new(env!("CARGO_BIN_EXE_hcswarm"));
        command.args(args);
        Self::start(command)
    }

    /// Starts `command` with its output piped here.
    pub fn start(mut command: Command) -> Self {
        let mut child = command
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("the command runs");
        let (tx, lines) = mpsc::channel();
        let out: Vec<Box<dyn std::io::Read + Send>> = vec![
            Box::new(child.stdout.take().unwrap()),
            Box::new(child.stderr.take().unwrap()),
        ];
        for stream in out {
            let tx = tx.clone();
            std::thread::spawn(move || {
                for line in std::io::BufReader::new(stream)
                    .lines()
                    .map_while(Result::ok)
                {
                    let _ = tx.send(strip_ansi(&line));
                }
            });
        }
        Self {
            child,
            lines,
            seen: Vec::new(),
        }
    }

    /// Takes in the lines printed so far.
    pub fn pump(&mut self) {
        self.seen.extend(self.lines.try_iter());
    }

    /// Waits until `done(lines)` holds, at most `secs`; panics naming `what` otherwise.
    pub fn wait_until(&mut self, what: &str, secs: u64, done: impl Fn(&[String]) -> bool) {
        let deadline = Instant::now() + Duration::from_secs(secs);
        while !done(&self.seen) {
            let left = deadline.saturating_duration_since(Instant::now());
            match self
                .lines
                .recv_timeout(left.min(Duration::from_millis(100)))
            {
                Ok(line) => self.seen.push(line),
                Err(_) if Instant::now() >= deadline => {
                    panic!("{what} not seen in {secs} s:\n{}", self.seen.join("\n"))
                }
                Err(_) => {}
            }
        }
    }

    /// Waits for a line containing `text`, at most `secs`; the line.
    pub fn wait_for(&mut self, text: &str, secs: u64) -> String {
        self.wait_until(&format!("a line with {text:?}"), secs, |l| {
            l.iter().any(|l| l.contains(text))
        });
        self.seen.iter().find(|l| l.contains(text)).unwrap().clone()
    }

    /// The first word after `marker` on the first line that has it, waiting at most `secs`
    /// (e.g. the address after `admin API on http://`).
    pub fn word_after(&mut self, marker: &str, secs: u64) -> String {
        let find = |lines: &[String]| {
            lines.iter().find_map(|l| {
                let rest = &l[l.find(marker)? + marker.len()..];
                let word = rest
                    .split(|c: char| c.is_whitespace() || c == ',' || c == ';')
                    .next()?;
                (!word.is_empty()).then(|| word.to_owned())
            })
        };
        self.wait_until(&format!("a line with {marker:?}"), secs, |l| {
            find(l).is_some()
        });
        find(&self.seen).unwrap()
    }

    /// The Zenoh endpoint with `scheme` (`tcp`, `tls`) it listens on, from the line
    /// `zenoh listening on <endpoint>` it prints for each endpoint it has bound, waiting at
    /// most `secs`: a process told to listen on port 0 says which port it got, so no test
    /// looks for a free port and hopes it stays free.
    pub fn zenoh_endpoint(&mut self, scheme: &str, secs: u64) -> String {
        let prefix = format!("{scheme}/");
        let find = |lines: &[String]| {
            lines.iter().find_map(|l| {
                let rest = &l[l.find(ZENOH_LISTENING)? + ZENOH_LISTENING.len()..];
                let endpoint = rest.split_whitespace().next()?.trim_end_matches(',');
                endpoint.starts_with(&prefix).then(|| endpoint.to_owned())
            })
        };
        self.wait_until(
            &format!("a line {ZENOH_LISTENING:?} with a {prefix} endpoint"),
            secs,
            |l| find(l).is_some(),
        );
        find(&self.seen).unwrap()
    }

    /// Sends `signal` (`-INT`, `-KILL`, ...); whether `kill` succeeded.
    pub fn signal(&self, signal: &str) -> bool {
        Command::new("kill")
            .args([signal, &self.child.id().to_string()])
            .status()
            .is_ok_and(|s| s.success())
    }

    /// Everything it printed, once it has exited (at most `secs`).
    pub fn finish(mut self, secs: u64) -> Vec<String> {
        let deadline = Instant::now() + Duration::from_secs(secs);
        while self.child.try_wait().unwrap().is_none() {
            assert!(Instant::now() < deadline, "it did not exit in {secs} s");
            std::thread::sleep(Duration::from_millis(50));
        }
        // Its last lines may still be on their way through the reader threads: they are all
        // in once both threads have met the end of their pipe and hung up. A process that
        // left a child of its own holding a pipe open gets 10 s more, then what came.
        let drained = Instant::now() + Duration::from_secs(10);
        loop {
            let left = drained.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => self.seen.push(line),
                Err(_) => break,
            }
        }
        std::mem::take(&mut self.seen)
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `line` without its ANSI escape sequences.
pub fn strip_ansi(line: &str) -> String {
    let mut out = String::with_capacity(line.len());
    let mut chars = line.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for c in chars.by_ref() {
                if c.is_ascii_alphabetic() {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// Episode 0's row of `hcswarm sim-node`'s table (`| episode | steps | success |
/// collisions | late ticks |`) from its output, and its cells (`cells[3]` is success).
pub fn first_episode(node_out: &[String]) -> (String, Vec<String>) {
    let row = node_out
        .iter()
        .find(|l| l.starts_with("| 0 |"))
        .unwrap_or_else(|| panic!("no episode row:\n{}", node_out.join("\n")));
    let cells = row.split('|').map(|c| c.trim().to_owned()).collect();
    (row.clone(), cells)
}
