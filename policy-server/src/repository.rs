//! The bundle repository on disk, which survives restarts.
//!
//! ```text
//! ROOT/bundles/NAME/VERSION/   verified bundles, each moved in by one rename
//! ROOT/incoming/               uploads being written and validated (cleared at start)
//! ROOT/state.json              the active bundle and the activation history, replaced by rename
//! ```
//!
//! A crash at any moment leaves either the old or the new state, never a partial bundle
//! under `bundles/`.

use hcswarm_bundle::{BundleFiles, Manifest, read_bundle};
use hcswarm_core::check_chunk;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A bundle's name and version.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct BundleId {
    pub name: String,
    pub version: String,
}

impl std::fmt::Display for BundleId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.name, self.version)
    }
}

/// Persisted choice of the active bundle.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RepositoryState {
    pub active: Option<BundleId>,
    /// Earlier active bundles, oldest first; rollback returns to the last one.
    pub history: Vec<BundleId>,
}

/// One entry of the repository index.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IndexEntry {
    pub name: String,
    pub version: String,
    /// `READY` when the manifest reads, else `UNAVAILABLE`.
    pub state: String,
    pub active: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
}

/// Repository failures, each mapped to an HTTP status by the admin API.
#[derive(Debug, thiserror::Error)]
pub enum RepositoryError {
    #[error("{0}")]
    InvalidName(String),
    #[error("bundle {0} already exists")]
    Exists(BundleId),
    #[error("bundle {0} does not exist")]
    NotFound(BundleId),
    #[error("bundle {0} is active; activate another version before deleting it")]
    Active(BundleId),
    #[error("no earlier bundle to roll back to")]
    NoHistory,
    #[error("invalid bundle: {0}")]
    Invalid(#[from] hcswarm_bundle::BundleError),
    #[error("repository storage failed at {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("state.json does not parse: {0}")]
    State(serde_json::Error),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> RepositoryError + '_ {
    move |source| RepositoryError::Io {
        path: path.to_owned(),
        source,
    }
}

/// The repository rooted at one directory.
pub struct Repository {
    root: PathBuf,
}

impl Repository {
    /// Opens (creating if needed) the repository at `root` and clears unfinished uploads.
    pub fn open(root: &Path) -> Result<Self, RepositoryError> {
        let this = Self {
            root: root.to_owned(),
        };
        std::fs::create_dir_all(this.bundles_dir()).map_err(io(root))?;
        let incoming = this.incoming_dir();
        if incoming.exists() {
            std::fs::remove_dir_all(&incoming).map_err(io(&incoming))?;
        }
        std::fs::create_dir_all(&incoming).map_err(io(&incoming))?;
        Ok(this)
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    fn bundles_dir(&self) -> PathBuf {
        self.root.join("bundles")
    }

    fn incoming_dir(&self) -> PathBuf {
        self.root.join("incoming")
    }

    fn state_path(&self) -> PathBuf {
        self.root.join("state.json")
    }

    /// Validates a name and version as path components.
    pub fn id(name: &str, version: &str) -> Result<BundleId, RepositoryError> {
        check_chunk("bundle name", name)
            .map_err(|e| RepositoryError::InvalidName(e.to_string()))?;
        check_chunk("bundle version", version)
            .map_err(|e| RepositoryError::InvalidName(e.to_string()))?;
        Ok(BundleId {
            name: name.to_owned(),
            version: version.to_owned(),
        })
    }

    /// Directory of a stored bundle.
    pub fn bundle_dir(&self, id: &BundleId) -> PathBuf {
        self.bundles_dir().join(&id.name).join(&id.version)
    }

    pub fn contains(&self, id: &BundleId) -> bool {
        self.bundle_dir(id).join("manifest.json").is_file()
    }

    /// Reads and verifies a stored bundle.
    pub fn load(&self, id: &BundleId) -> Result<BundleFiles, RepositoryError> {
        if !self.contains(id) {
            return Err(RepositoryError::NotFound(id.clone()));
        }
        Ok(read_bundle(&self.bundle_dir(id))?)
    }

    /// The manifest of a stored bundle.
    pub fn manifest(&self, id: &BundleId) -> Result<Manifest, RepositoryError> {
        Ok(self.load(id)?.manifest)
    }

    /// A fresh, empty directory under `incoming/` for an upload.
    pub fn staging_dir(&self) -> Result<PathBuf, RepositoryError> {
        static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        let dir = self
            .incoming_dir()
            .join(format!("{}-{nanos}-{n}", std::process::id()));
        std::fs::create_dir_all(&dir).map_err(io(&dir))?;
        Ok(dir)
    }

    /// Moves a validated staging directory into place as `id`, by one rename, after every
    /// file in it and the directory itself reached the disk: a crash leaves either the whole
    /// bundle or none of it.
    pub fn commit(&self, staging: &Path, id: &BundleId) -> Result<(), RepositoryError> {
        let target = self.bundle_dir(id);
        if target.exists() {
            return Err(RepositoryError::Exists(id.clone()));
        }
        let parent = target.parent().expect("bundle dirs have a parent");
        std::fs::create_dir_all(parent).map_err(io(parent))?;
        for entry in std::fs::read_dir(staging).map_err(io(staging))? {
            let path = entry.map_err(io(staging))?.path();
            if path.is_file() {
                std::fs::File::open(&path)
                    .and_then(|f| f.sync_all())
                    .map_err(io(&path))?;
            }
        }
        sync_dir(staging);
        std::fs::rename(staging, &target).map_err(io(&target))?;
        sync_dir(parent);
        Ok(())
    }

    /// Removes a stored bundle (the caller checks it is not active).
    pub fn delete(&self, id: &BundleId) -> Result<(), RepositoryError> {
        let dir = self.bundle_dir(id);
        if !dir.exists() {
            return Err(RepositoryError::NotFound(id.clone()));
        }
        // Rename first so a crash never leaves half a bundle under bundles/.
        let trash = self.staging_dir()?;
        std::fs::remove_dir(&trash).map_err(io(&trash))?;
        std::fs::rename(&dir, &trash).map_err(io(&dir))?;
        std::fs::remove_dir_all(&trash).map_err(io(&trash))?;
        let name_dir = self.bundles_dir().join(&id.name);
        let _ = std::fs::remove_dir(name_dir); // only succeeds when empty
        Ok(())
    }

    /// Every stored bundle.
    pub fn index(&self, active: Option<&BundleId>) -> Result<Vec<IndexEntry>, RepositoryError> {
        let mut out = BTreeMap::new();
        let dir = self.bundles_dir();
        for name in std::fs::read_dir(&dir).map_err(io(&dir))? {
            let name = name.map_err(io(&dir))?;
            if !name.path().is_dir() {
                continue;
            }
            let name_dir = name.path();
            for version in std::fs::read_dir(&name_dir).map_err(io(&name_dir))? {
                let version = version.map_err(io(&name_dir))?;
                let id = BundleId {
                    name: name.file_name().to_string_lossy().into_owned(),
                    version: version.file_name().to_string_lossy().into_owned(),
                };
                let manifest_path = version.path().join("manifest.json");
                let reason = match std::fs::read(&manifest_path) {
                    Ok(text) => match serde_json::from_slice::<Manifest>(&text) {
                        Ok(m) => m.validate().err().map(|e| e.to_string()),
                        Err(e) => Some(format!("manifest.json does not parse: {e}")),
                    },
                    Err(e) => Some(format!("manifest.json unreadable: {e}")),
                };
                let entry = IndexEntry {
                    active: active == Some(&id),
                    state: if reason.is_none() {
                        "READY"
                    } else {
                        "UNAVAILABLE"
                    }
                    .into(),
                    name: id.name.clone(),
                    version: id.version.clone(),
                    reason,
                };
                out.insert(id, entry);
            }
        }
        Ok(out.into_values().collect())
    }

    /// The persisted state (default when none was written yet).
    pub fn state(&self) -> Result<RepositoryState, RepositoryError> {
        let path = self.state_path();
        match std::fs::read(&path) {
            Ok(text) => serde_json::from_slice(&text).map_err(RepositoryError::State),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(RepositoryState::default()),
            Err(e) => Err(io(&path)(e)),
        }
    }

    /// Replaces the persisted state atomically (write, sync, rename).
    pub fn save_state(&self, state: &RepositoryState) -> Result<(), RepositoryError> {
        let path = self.state_path();
        let tmp = self.root.join("state.json.tmp");
        let text = serde_json::to_vec_pretty(state).expect("state serialises");
        {
            use std::io::Write;
            let mut f = std::fs::File::create(&tmp).map_err(io(&tmp))?;
            f.write_all(&text).map_err(io(&tmp))?;
            f.sync_all().map_err(io(&tmp))?;
        }
        std::fs::rename(&tmp, &path).map_err(io(&path))?;
        sync_dir(&self.root);
        Ok(())
    }
}

/// Flushes a directory's entries to disk where the platform allows it.
fn sync_dir(dir: &Path) {
    if let Ok(f) = std::fs::File::open(dir) {
        let _ = f.sync_all();
    }
}
