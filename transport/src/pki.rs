//! A swarm's certificate authority and its members' certificates, for mutual TLS between
//! Zenoh sessions: a test CA for a lab, made with [`write_swarm_pki`] (`hcswarm zenoh-pki`).
//!
//! A production site with its own PKI issues the same things: a certificate per process whose
//! common name is its identity (`robot-3`, `policy-server`, ...; [`crate::security`]), usable
//! for both server and client authentication (peers both accept and open links), with the
//! host names or addresses it listens on as subject alternative names.

use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    Issuer, KeyPair, KeyUsagePurpose,
};
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

/// Making or writing the certificates failed.
#[derive(Debug, thiserror::Error)]
pub enum PkiError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("certificate: {0}")]
    Certificate(#[from] rcgen::Error),
    #[error("identity {0:?} is not a valid key chunk (1-64 letters, digits, '-', '_', '.')")]
    BadIdentity(String),
}

/// What [`write_swarm_pki`] did.
#[derive(Debug, Default, PartialEq, Eq)]
pub struct PkiReport {
    /// Whether a new authority was made (false: the one in the directory issued).
    pub new_authority: bool,
    /// Identities issued now.
    pub issued: Vec<String>,
    /// Identities that already had a certificate and were left alone.
    pub kept: Vec<String>,
}

fn write(path: &Path, text: &str, secret: bool) -> Result<(), PkiError> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let io = |source| PkiError::Io {
        path: path.to_owned(),
        source,
    };
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(if secret { 0o600 } else { 0o644 })
        .open(path)
        .map_err(io)?;
    file.write_all(text.as_bytes()).map_err(io)?;
    file.sync_all().map_err(io)
}

fn validity(params: &mut CertificateParams, days: u32) {
    let now = SystemTime::now();
    // A day of slack for hosts whose clocks are behind.
    params.not_before = (now - Duration::from_secs(86_400)).into();
    params.not_after = (now + Duration::from_secs(86_400 * u64::from(days))).into();
}

fn named(name: &str) -> DistinguishedName {
    let mut dn = DistinguishedName::new();
    dn.push(DnType::CommonName, name);
    dn
}

/// Writes into `dir` a certificate authority (`ca.pem`, `ca.key`) unless it holds one
/// already, and for each identity without one a certificate `<identity>.pem` and key
/// `<identity>.key` (mode 0600), valid for `days` days from now, for the names and addresses
/// in `hosts`. Existing files are never overwritten; adding robots later issues only theirs.
pub fn write_swarm_pki(
    dir: &Path,
    identities: &[String],
    hosts: &[String],
    days: u32,
) -> Result<PkiReport, PkiError> {
    let io = |path: &Path| {
        let path = path.to_owned();
        move |source| PkiError::Io { path, source }
    };
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    for identity in identities {
        if hcswarm_core::check_chunk("identity", identity).is_err() {
            return Err(PkiError::BadIdentity(identity.clone()));
        }
    }
    let (ca_pem, ca_key) = (dir.join("ca.pem"), dir.join("ca.key"));
    let mut report = PkiReport::default();
    let issuer = if ca_key.exists() {
        let key = KeyPair::from_pem(&std::fs::read_to_string(&ca_key).map_err(io(&ca_key))?)?;
        let cert = std::fs::read_to_string(&ca_pem).map_err(io(&ca_pem))?;
        Issuer::from_ca_cert_pem(&cert, key)?
    } else {
        let key = KeyPair::generate()?;
        let mut params = CertificateParams::default();
        params.distinguished_name = named("hcswarm swarm authority");
        params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
        params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
        validity(&mut params, days);
        let cert = params.self_signed(&key)?;
        write(&ca_key, &key.serialize_pem(), true)?;
        write(&ca_pem, &cert.pem(), false)?;
        report.new_authority = true;
        Issuer::new(params, key)
    };
    for identity in identities {
        let (pem, key_path) = (
            dir.join(format!("{identity}.pem")),
            dir.join(format!("{identity}.key")),
        );
        if pem.exists() {
            report.kept.push(identity.clone());
            continue;
        }
        let key = KeyPair::generate()?;
        let mut params = CertificateParams::new(hosts.to_vec())?;
        params.distinguished_name = named(identity);
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        validity(&mut params, days);
        let cert = params.signed_by(&key, &issuer)?;
        write(&key_path, &key.serialize_pem(), true)?;
        write(&pem, &cert.pem(), false)?;
        report.issued.push(identity.clone());
    }
    Ok(report)
}
