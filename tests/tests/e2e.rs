//! End-to-end tests: one harness, one module per area.

mod chaos;
mod epuck;
mod fuzz_corpus;
mod record;
mod safety_closed_loop;
mod safety_properties;
mod swarm;
mod view;

/// Tests that time the whole stack take turns: the chaos soak and the stop bound measure
/// what a loaded host does, not what two of them at once do.
static TIMED_STACK: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn timed_stack_turn() -> std::sync::MutexGuard<'static, ()> {
    TIMED_STACK.lock().unwrap_or_else(|e| e.into_inner())
}
