//! Credentials for mutual TLS over Zenoh (`etcnet certs`, `etcnet run --tls`): a certificate
//! authority made for one deployment, and for each node a certificate naming its address,
//! signed by that authority. The authority's private key is never written: once the nodes'
//! certificates exist nobody can sign another, so a node accepts these peers and no one else.

#[cfg(feature = "zenoh")]
use std::io::Write;
#[cfg(feature = "zenoh")]
use std::os::unix::fs::DirBuilderExt;
use std::path::{Path, PathBuf};

use anyhow::Result;
#[cfg(feature = "zenoh")]
use anyhow::{Context, bail};
#[cfg(feature = "zenoh")]
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};

/// The authority's certificate in a credentials directory.
pub const CA: &str = "ca.pem";

/// One node's files in a credentials directory: its certificate and its private key.
pub fn files(dir: &Path, name: &str) -> (PathBuf, PathBuf) {
    (dir.join(format!("{name}.pem")), dir.join(format!("{name}.key")))
}

/// A host of `etcnet certs`: `NAME=ADDRESS` (e.g. `plant=10.0.0.1`); the address (an IP address
/// or a DNS name) is what the peers' endpoints name, and what their TLS checks.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Host {
    pub name: String,
    pub address: String,
}

impl std::str::FromStr for Host {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (name, address) = s.split_once('=').ok_or_else(|| format!("expected NAME=ADDRESS, got {s:?}"))?;
        let plain = |c: char| c.is_ascii_alphanumeric() || c == '-' || c == '_';
        if name.is_empty() || !name.chars().all(plain) {
            return Err(format!(
                "bad host name {name:?}: letters, digits, - and _ only (it names its files)"
            ));
        }
        if address.is_empty() {
            return Err(format!("no address for host {name:?}"));
        }
        Ok(Host { name: name.into(), address: address.into() })
    }
}

/// Makes a new authority and a certificate and key for each of `hosts` in `dir` (created,
/// private, if missing): [`CA`], and [`files`] per host. Returns the files written.
#[cfg(feature = "zenoh")]
pub fn make(dir: &Path, hosts: &[Host]) -> Result<Vec<PathBuf>> {
    if hosts.is_empty() {
        bail!("no host to make a certificate for");
    }
    std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(dir)
        .with_context(|| format!("cannot create {}", dir.display()))?;
    let failed = |what: &str| {
        let what = what.to_string();
        move |e: rcgen::Error| anyhow::anyhow!("cannot make {what}: {e}")
    };
    let mut ca = CertificateParams::new(Vec::<String>::new()).map_err(failed("the authority"))?;
    ca.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca.distinguished_name.push(DnType::CommonName, "etcnet authority");
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::DigitalSignature];
    let ca_key = KeyPair::generate().map_err(failed("the authority's key"))?;
    let ca_cert = ca.self_signed(&ca_key).map_err(failed("the authority"))?;
    let issuer = Issuer::new(ca, ca_key);
    let mut written = vec![dir.join(CA)];
    write(&written[0], ca_cert.pem().as_bytes(), 0o644)?;
    for host in hosts {
        let mut params = CertificateParams::new(vec![host.address.clone()])
            .map_err(failed(&format!("a certificate for {}", host.address)))?;
        params.distinguished_name.push(DnType::CommonName, format!("etcnet {}", host.name));
        params.extended_key_usages =
            vec![ExtendedKeyUsagePurpose::ServerAuth, ExtendedKeyUsagePurpose::ClientAuth];
        let key = KeyPair::generate().map_err(failed("a key"))?;
        let cert =
            params.signed_by(&key, &issuer).map_err(failed(&format!("the certificate of {}", host.name)))?;
        let (cert_path, key_path) = files(dir, &host.name);
        write(&cert_path, cert.pem().as_bytes(), 0o644)?;
        write(&key_path, key.serialize_pem().as_bytes(), 0o600)?;
        written.extend([cert_path, key_path]);
    }
    Ok(written)
}

/// Writes `bytes` to `path` with permissions `mode` (also when it existed with others), whole
/// or not at all (`sim::files`).
#[cfg(feature = "zenoh")]
fn write(path: &Path, bytes: &[u8], mode: u32) -> Result<()> {
    sim::files::write_atomic_mode(path, Some(mode), |w| Ok(w.write_all(bytes)?))
}

/// Certificates are for Zenoh's TLS, which this build leaves out.
#[cfg(not(feature = "zenoh"))]
pub fn make(_dir: &Path, _hosts: &[Host]) -> Result<Vec<PathBuf>> {
    anyhow::bail!(crate::NO_ZENOH)
}

#[cfg(all(test, feature = "zenoh"))]
mod tests {
    use super::*;

    #[test]
    fn hosts_parse_and_bad_ones_are_named() {
        assert_eq!("plant=10.0.0.1".parse(), Ok(Host { name: "plant".into(), address: "10.0.0.1".into() }));
        assert!("plant".parse::<Host>().unwrap_err().contains("NAME=ADDRESS"));
        assert!("a/b=1.2.3.4".parse::<Host>().unwrap_err().contains("a/b"));
        assert!("plant=".parse::<Host>().unwrap_err().contains("plant"));
    }

    #[test]
    fn an_authority_and_one_private_key_per_host_are_written() {
        let dir = std::env::temp_dir().join(format!("etcnet-certs-{}", std::process::id()));
        let hosts: Vec<Host> =
            ["plant=127.0.0.1", "observer=localhost"].iter().map(|h| h.parse().unwrap()).collect();
        let written = make(&dir, &hosts).unwrap();
        assert_eq!(written.len(), 5);
        use std::os::unix::fs::PermissionsExt;
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&dir), 0o700);
        assert_eq!(mode(&files(&dir, "plant").1), 0o600);
        assert!(std::fs::read_to_string(dir.join(CA)).unwrap().starts_with("-----BEGIN CERTIFICATE-----"));
        assert!(std::fs::read_to_string(files(&dir, "observer").1).unwrap().contains("PRIVATE KEY"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
