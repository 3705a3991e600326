//! End-to-end tests: one harness, one module per area.

mod chaos;
mod epuck;
mod fleet;
mod fuzz_corpus;
mod python_parity;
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

/// Uploads `manifest` with `files` to the admin API at `admin` (`http://HOST:PORT`), activated
/// on arrival when `activate`.
fn upload_bundle(
    admin: &str,
    token: &str,
    manifest: &hcswarm_bundle::Manifest,
    files: &std::collections::BTreeMap<String, Vec<u8>>,
    activate: bool,
) -> reqwest::blocking::Response {
    let mut form = reqwest::blocking::multipart::Form::new().part(
        "manifest.json",
        reqwest::blocking::multipart::Part::bytes(serde_json::to_vec(manifest).unwrap())
            .file_name("manifest.json"),
    );
    for (name, bytes) in files {
        form = form.part(
            name.clone(),
            reqwest::blocking::multipart::Part::bytes(bytes.clone()).file_name(name.clone()),
        );
    }
    reqwest::blocking::Client::new()
        .post(format!(
            "{admin}/v2/repository/models/{}/versions/{}?activate={activate}",
            manifest.name, manifest.version
        ))
        .bearer_auth(token)
        .multipart(form)
        .send()
        .unwrap()
}
