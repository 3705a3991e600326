//! The chaos soak, long: the whole stack on loopback under faults from a seeded schedule
//! (tests/tests/chaos.rs). `HCSWARM_SOAK_SECONDS` (default 1800) and `HCSWARM_SOAK_SEED`
//! (default 1); prints the report as a Markdown table.
//!
//! ```sh
//! cargo bench --profile dev -p hcswarm-tests --bench soak
//! ```

#[allow(dead_code)]
#[path = "../tests/chaos.rs"]
mod chaos;

fn main() {
    let var = |name: &str, default: u64| {
        std::env::var(name)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(default)
    };
    let config = chaos::SoakConfig {
        duration: std::time::Duration::from_secs(var("HCSWARM_SOAK_SECONDS", 1800)),
        seed: var("HCSWARM_SOAK_SEED", 1),
    };
    eprintln!("soak: {config:?}");
    let report = chaos::soak(&config);
    println!("{}", report.table());
    let failed = report.collisions > 0
        || report.longest_stale_drive > std::time::Duration::ZERO
        || report.bad_uploads_accepted > 0;
    if failed {
        eprintln!("the soak failed: {report:#?}");
        std::process::exit(1);
    }
}
