//! A client of the admin API: the upload of a bundle directory, as `hcswarm models push`,
//! the demo and the tests send it.

use hcswarm_bundle::{BundleError, read_bundle};

/// Why an upload could not be built.
#[derive(Debug, thiserror::Error)]
pub enum UploadError {
    /// The directory holds no readable bundle.
    #[error("reading the bundle in {dir}: {source}")]
    Bundle { dir: String, source: BundleError },
}

/// The upload of the bundle in `dir` to the admin API at `base` (activated on arrival when
/// `activate`).
pub fn upload_request(
    client: &reqwest::blocking::Client,
    base: &str,
    token: &str,
    dir: &std::path::Path,
    activate: bool,
) -> Result<reqwest::blocking::RequestBuilder, UploadError> {
    let bundle_error = |source| UploadError::Bundle {
        dir: dir.display().to_string(),
        source,
    };
    let bundle = read_bundle(dir).map_err(bundle_error)?;
    let manifest = std::fs::read(dir.join("manifest.json")).map_err(|source| {
        bundle_error(BundleError::Io {
            path: dir.join("manifest.json"),
            source,
        })
    })?;
    let mut form = reqwest::blocking::multipart::Form::new().part(
        "manifest.json",
        reqwest::blocking::multipart::Part::bytes(manifest).file_name("manifest.json"),
    );
    for (name, bytes) in bundle.files {
        form = form.part(
            name.clone(),
            reqwest::blocking::multipart::Part::bytes(bytes).file_name(name),
        );
    }
    let m = &bundle.manifest;
    Ok(client
        .post(format!(
            "{}/v2/repository/models/{}/versions/{}?activate={activate}",
            base.trim_end_matches('/'),
            m.name,
            m.version
        ))
        .bearer_auth(token)
        .multipart(form))
}
