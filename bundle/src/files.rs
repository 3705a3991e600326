//! Bundles on disk: writing with checksums, reading with verification.

use crate::manifest::{Manifest, ManifestError};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Why a bundle could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum BundleError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("manifest.json does not parse: {0}")]
    ManifestSyntax(#[from] serde_json::Error),
    #[error("invalid manifest: {0}")]
    Manifest(#[from] ManifestError),
    #[error("bundle has no file {0}")]
    MissingFile(String),
    #[error("checksum mismatch for {file}: manifest says {expected}, file has {actual}")]
    Checksum {
        file: String,
        expected: String,
        actual: String,
    },
}

/// A bundle's manifest and file contents, verified.
#[derive(Clone, Debug)]
pub struct BundleFiles {
    pub manifest: Manifest,
    /// File name to contents, for every file the manifest lists.
    pub files: BTreeMap<String, Vec<u8>>,
}

impl BundleFiles {
    /// Builds from a manifest and file contents, verifying checksums and the manifest.
    pub fn verify(
        manifest: Manifest,
        files: BTreeMap<String, Vec<u8>>,
    ) -> Result<Self, BundleError> {
        manifest.validate()?;
        for (name, expected) in &manifest.files {
            let bytes = files
                .get(name)
                .ok_or_else(|| BundleError::MissingFile(name.clone()))?;
            let actual = sha256_hex(bytes);
            if &actual != expected {
                return Err(BundleError::Checksum {
                    file: name.clone(),
                    expected: expected.clone(),
                    actual,
                });
            }
        }
        let files = files
            .into_iter()
            .filter(|(name, _)| manifest.files.contains_key(name))
            .collect();
        Ok(Self { manifest, files })
    }

    /// The bytes of a listed file.
    pub fn file(&self, name: &str) -> Option<&[u8]> {
        self.files.get(name).map(Vec::as_slice)
    }
}

/// Lower-case hex SHA-256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> BundleError + '_ {
    move |source| BundleError::Io {
        path: path.to_owned(),
        source,
    }
}

/// Writes `files` and a manifest whose `files` checksums are filled in, into `dir`
/// (created if needed). Returns the manifest as written.
pub fn write_bundle(
    dir: &Path,
    mut manifest: Manifest,
    files: &[(&str, &[u8])],
) -> Result<Manifest, BundleError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    manifest.files = files
        .iter()
        .map(|(name, bytes)| (name.to_string(), sha256_hex(bytes)))
        .collect();
    manifest.validate()?;
    for (name, bytes) in files {
        let path = dir.join(name);
        std::fs::write(&path, bytes).map_err(io(&path))?;
    }
    let path = dir.join("manifest.json");
    let text = serde_json::to_string_pretty(&manifest)?;
    std::fs::write(&path, text).map_err(io(&path))?;
    Ok(manifest)
}

/// Reads and verifies the bundle in `dir`.
pub fn read_bundle(dir: &Path) -> Result<BundleFiles, BundleError> {
    let path = dir.join("manifest.json");
    let text = std::fs::read(&path).map_err(io(&path))?;
    let manifest: Manifest = serde_json::from_slice(&text)?;
    manifest.validate()?;
    let mut files = BTreeMap::new();
    for name in manifest.files.keys() {
        let path = dir.join(name);
        match std::fs::read(&path) {
            Ok(bytes) => {
                files.insert(name.clone(), bytes);
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(BundleError::MissingFile(name.clone()));
            }
            Err(e) => return Err(io(&path)(e)),
        }
    }
    BundleFiles::verify(manifest, files)
}
