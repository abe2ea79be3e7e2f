//! A project CA and the certificates it issues (rcgen), as PEM.
//!
//! Every leaf certificate is valid for both TLS roles, because either side
//! may dial: the robot is a QUIC server when it listens and a client when it
//! dials a listening operator station. Its subject alternative names are the
//! peer's name (what the other side checks), `localhost` and the loopback
//! addresses.

use std::fs;
use std::path::{Path, PathBuf};

use rcgen::{
    BasicConstraints, CertificateParams, CertifiedIssuer, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    KeyPair, KeyUsagePurpose,
};

/// A certificate and its private key, PEM.
#[derive(Debug, Clone)]
pub struct PemPair {
    /// The certificate.
    pub cert: String,
    /// The private key (PKCS#8).
    pub key: String,
}

/// A certificate authority that can issue peer certificates.
pub struct Authority {
    issuer: CertifiedIssuer<'static, KeyPair>,
}

/// A certificate could not be made or written.
#[derive(Debug, thiserror::Error)]
pub enum CertError {
    /// rcgen refused the parameters (e.g. a name that is not a DNS name).
    #[error("cannot make a certificate for `{name}`: {source}")]
    Generate {
        /// The subject.
        name: String,
        /// What rcgen said.
        source: rcgen::Error,
    },
    /// A file could not be written.
    #[error("cannot write {path}: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },
    /// `init` would overwrite an existing CA.
    #[error("{0} already exists: choose another --out directory or remove it first")]
    Exists(PathBuf),
}

impl Authority {
    /// A new CA with a fresh key, named `name`.
    pub fn new(name: &str) -> Result<Authority, CertError> {
        let err = |source| CertError::Generate {
            name: name.into(),
            source,
        };
        let mut params = CertificateParams::new(Vec::<String>::new()).map_err(err)?;
        params.distinguished_name = subject(name);
        params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
        params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
        let key = KeyPair::generate().map_err(err)?;
        let issuer = CertifiedIssuer::self_signed(params, key).map_err(err)?;
        Ok(Authority { issuer })
    }

    /// The CA certificate, PEM: what each side trusts.
    pub fn cert_pem(&self) -> String {
        self.issuer.pem()
    }

    /// The CA's private key, PEM: keep it offline; it can issue more peers.
    pub fn key_pem(&self) -> String {
        self.issuer.key().serialize_pem()
    }

    /// A certificate for the peer `name`, for both TLS roles.
    pub fn issue(&self, name: &str) -> Result<PemPair, CertError> {
        let err = |source| CertError::Generate {
            name: name.into(),
            source,
        };
        let sans = vec![name.to_string(), "localhost".into(), "127.0.0.1".into(), "::1".into()];
        let mut params = CertificateParams::new(sans).map_err(err)?;
        params.distinguished_name = subject(name);
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth, ExtendedKeyUsagePurpose::ClientAuth];
        let key = KeyPair::generate().map_err(err)?;
        let cert = params.signed_by(&key, &self.issuer).map_err(err)?;
        Ok(PemPair {
            cert: cert.pem(),
            key: key.serialize_pem(),
        })
    }
}

fn subject(name: &str) -> DistinguishedName {
    let mut dn = DistinguishedName::new();
    dn.push(DnType::CommonName, name);
    dn
}

/// The files of a certificate directory: `ca.pem`, and `NAME.pem` +
/// `NAME.key` per peer.
pub fn cert_path(dir: &Path, name: &str) -> PathBuf {
    dir.join(format!("{name}.pem"))
}

/// The private key file of peer `name` in `dir`.
pub fn key_path(dir: &Path, name: &str) -> PathBuf {
    dir.join(format!("{name}.key"))
}

/// The CA certificate file in `dir`.
pub fn ca_path(dir: &Path) -> PathBuf {
    dir.join("ca.pem")
}

/// Creates `dir` with a new CA (`ca.pem`, `ca.key`), the robot's pair and
/// one pair per operator. Refuses to overwrite an existing CA. Returns the
/// files written.
pub fn init_dir(dir: &Path, robot: &str, operators: &[String]) -> Result<Vec<PathBuf>, CertError> {
    if ca_path(dir).exists() {
        return Err(CertError::Exists(ca_path(dir)));
    }
    fs::create_dir_all(dir).map_err(|source| CertError::Write {
        path: dir.into(),
        source,
    })?;
    let ca = Authority::new("teleop CA")?;
    let mut written = Vec::new();
    write(&ca_path(dir), &ca.cert_pem(), false, &mut written)?;
    write(&dir.join("ca.key"), &ca.key_pem(), true, &mut written)?;
    for name in std::iter::once(robot).chain(operators.iter().map(String::as_str)) {
        let pair = ca.issue(name)?;
        write(&cert_path(dir, name), &pair.cert, false, &mut written)?;
        write(&key_path(dir, name), &pair.key, true, &mut written)?;
    }
    Ok(written)
}

fn write(path: &Path, text: &str, private: bool, written: &mut Vec<PathBuf>) -> Result<(), CertError> {
    let err = |source| CertError::Write {
        path: path.into(),
        source,
    };
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    // Private keys are created unreadable to others, never chmod-ed after.
    let mode = if private { 0o600 } else { 0o644 };
    let mut file = fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(path)
        .map_err(err)?;
    file.write_all(text.as_bytes()).map_err(err)?;
    written.push(path.into());
    Ok(())
}
