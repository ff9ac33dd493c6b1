//! `taco web --tls`: HTTPS on the LAN, because WebXR needs a secure context anywhere but
//! localhost.
//!
//! The dashboard makes a self-signed certificate once, for every name this machine is reached
//! by (its host name, `<host>.local` for mDNS, `localhost`, `127.0.0.1`, `::1` and its interface
//! addresses), and keeps it in `--tls-dir` (`cert.pem`, `key.pem` readable by the owner only,
//! both written atomically). Later starts reuse it, so a headset that accepted it once keeps
//! trusting it; a new one is made only when the persisted pair is missing, unreadable or
//! mismatched, about to expire, or lacks one of the machine's required names (see
//! [`MachineNames`]), and the reason is logged.
//!
//! [`TlsListener`] serves it through `axum::serve`: a background task accepts TCP and runs each
//! handshake in its own task under a timeout, so a slow or broken client never holds up the
//! others; failed handshakes are logged at debug and counted ([`HandshakeStats`]).

use std::collections::BTreeSet;
use std::fmt;
use std::io::Write as _;
use std::net::{IpAddr, Ipv4Addr, Ipv6Addr};
use std::os::unix::fs::{DirBuilderExt as _, OpenOptionsExt as _, PermissionsExt as _};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use rustls::ServerConfig;
use rustls::pki_types::pem::PemObject as _;
use rustls::pki_types::{CertificateDer, PrivateKeyDer, PrivatePkcs8KeyDer};
use sha2::Digest as _;

/// The certificate's file in the TLS folder.
pub const CERT_FILE: &str = "cert.pem";
/// The private key's file in the TLS folder (mode 0600).
pub const KEY_FILE: &str = "key.pem";
/// How long a new certificate is valid: under the 825 days Apple platforms accept for a TLS
/// server certificate, even a user-trusted one.
pub const VALIDITY_DAYS: i64 = 800;
/// A persisted certificate this close to its end is replaced.
pub const RENEW_BEFORE_DAYS: i64 = 30;
const SECONDS_PER_DAY: i64 = 86_400;

mod listener;
pub use listener::{HANDSHAKE_TIMEOUT, HandshakeStats, TlsListener};

/// What can go wrong making, reading or serving the certificate.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    #[error("{what} {}: {source}", path.display())]
    Io {
        what: &'static str,
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{} holds no PEM {what}: {source}", path.display())]
    Pem {
        what: &'static str,
        path: PathBuf,
        source: rustls::pki_types::pem::Error,
    },
    #[error("{} is not an X.509 certificate: {source}", path.display())]
    Parse {
        path: PathBuf,
        source: x509_parser::error::X509Error,
    },
    #[error("making the certificate: {0}")]
    Generate(#[from] rcgen::Error),
    #[error("the TLS configuration: {0}")]
    Config(#[from] rustls::Error),
}

fn io_error<'a>(
    what: &'static str,
    path: &'a Path,
) -> impl FnOnce(std::io::Error) -> TlsError + 'a {
    move |source| TlsError::Io {
        what,
        path: path.to_owned(),
        source,
    }
}

/// A name a certificate covers (a subject alternative name). DNS names are lowercase.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum San {
    Dns(String),
    Ip(IpAddr),
}

impl San {
    /// A DNS name, lowercased.
    pub fn dns(name: &str) -> Self {
        Self::Dns(name.to_ascii_lowercase())
    }
}

impl fmt::Display for San {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Dns(n) => f.write_str(n),
            Self::Ip(ip) => write!(f, "{ip}"),
        }
    }
}

/// The names this machine is reached by.
///
/// `required` must all be covered for a persisted certificate to be reused: the host names,
/// loopback, and the IPv4 addresses of physical interfaces. `optional` names go into a new certificate but
/// a persisted one is not replaced for lacking them: IPv6 interface addresses come and go
/// (privacy addresses rotate daily), and replacing the certificate each time would make every
/// headset accept it again. Link-local addresses are left out: a browser cannot open them.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct MachineNames {
    pub required: BTreeSet<San>,
    pub optional: BTreeSet<San>,
    /// The address a LAN browser should use: the default route's, else the first IPv4 address
    /// of an interface that is not a container bridge.
    pub primary_ipv4: Option<Ipv4Addr>,
    /// The host name, if it is a usable DNS name.
    pub hostname: Option<String>,
}

/// Interfaces of containers, VMs and VPNs: their addresses come and go with the software that
/// made them, so a certificate covers them but is not replaced for lacking them.
const VIRTUAL_INTERFACES: [&str; 10] = [
    "docker",
    "br-",
    "veth",
    "virbr",
    "lxc",
    "cni",
    "tun",
    "wg",
    "tailscale",
    "zt",
];

impl MachineNames {
    /// This machine's names, from its host name and interfaces.
    pub fn current() -> Self {
        let interfaces = if_addrs::get_if_addrs().unwrap_or_else(|e| {
            tracing::warn!(error = %e, "listing the network interfaces; certifying loopback only");
            Vec::new()
        });
        let mut names = Self::from_parts(
            hostname().as_deref(),
            interfaces.iter().map(if_addrs::Interface::ip),
        );
        let physical = interfaces.iter().filter(|i| {
            !VIRTUAL_INTERFACES
                .iter()
                .any(|prefix| i.name.starts_with(prefix))
        });
        let first_physical_v4 = physical.filter_map(|i| match i.ip() {
            IpAddr::V4(v4) if usable(IpAddr::V4(v4)) => Some(v4),
            _ => None,
        });
        for i in &interfaces {
            let ip = San::Ip(i.ip());
            if VIRTUAL_INTERFACES.iter().any(|p| i.name.starts_with(p))
                && names.required.remove(&ip)
            {
                names.optional.insert(ip);
            }
        }
        names.primary_ipv4 = default_route_ipv4()
            .filter(|ip| names.required.contains(&San::Ip(IpAddr::V4(*ip))))
            .or(first_physical_v4.min());
        names
    }

    /// The names of a machine called `hostname` with interface addresses `addrs`.
    pub fn from_parts(hostname: Option<&str>, addrs: impl IntoIterator<Item = IpAddr>) -> Self {
        let mut required = BTreeSet::from([
            San::dns("localhost"),
            San::Ip(Ipv4Addr::LOCALHOST.into()),
            San::Ip(Ipv6Addr::LOCALHOST.into()),
        ]);
        let hostname = hostname
            .map(|h| h.trim().trim_end_matches('.').to_ascii_lowercase())
            .filter(|h| dns_name(h) && h != "localhost");
        if let Some(h) = &hostname {
            required.insert(San::dns(h));
            let short = h.split('.').next().unwrap_or(h);
            required.insert(San::Dns(format!("{short}.local")));
        }
        let mut optional = BTreeSet::new();
        for ip in addrs.into_iter().filter(|ip| usable(*ip)) {
            match ip {
                IpAddr::V4(_) => required.insert(San::Ip(ip)),
                IpAddr::V6(_) => optional.insert(San::Ip(ip)),
            };
        }
        let primary_ipv4 = required.iter().find_map(|s| match s {
            San::Ip(IpAddr::V4(v4)) if !v4.is_loopback() => Some(*v4),
            _ => None,
        });
        Self {
            required,
            optional,
            primary_ipv4,
            hostname,
        }
    }

    /// Every name a new certificate covers.
    pub fn all(&self) -> impl Iterator<Item = &San> {
        self.required.union(&self.optional)
    }

    /// The required names that `covered` lacks (none: a certificate for `covered` serves this
    /// machine).
    pub fn missing_from(&self, covered: &BTreeSet<San>) -> Vec<San> {
        self.required.difference(covered).cloned().collect()
    }

    /// The host a browser on the LAN should open: the primary address, else the host name.
    pub fn lan_host(&self) -> Option<String> {
        self.primary_ipv4
            .map(|ip| ip.to_string())
            .or_else(|| self.hostname.clone())
    }
}

/// An address worth certifying: not loopback (certified by name), unspecified, link-local or
/// multicast.
fn usable(ip: IpAddr) -> bool {
    let link_local = match ip {
        IpAddr::V4(v4) => v4.is_link_local(),
        IpAddr::V6(v6) => (v6.segments()[0] & 0xffc0) == 0xfe80,
    };
    !(ip.is_loopback() || ip.is_unspecified() || ip.is_multicast() || link_local)
}

/// A host name a certificate can carry: letters, digits, '-' and '.', in labels of 1..=63.
fn dns_name(name: &str) -> bool {
    name.len() <= 253
        && name.split('.').all(|label| {
            (1..=63).contains(&label.len())
                && label
                    .bytes()
                    .all(|b| b.is_ascii_alphanumeric() || b == b'-')
                && !label.starts_with('-')
                && !label.ends_with('-')
        })
}

/// The kernel's host name (Linux), if readable.
fn hostname() -> Option<String> {
    let name = std::fs::read_to_string("/proc/sys/kernel/hostname").ok()?;
    let name = name.trim();
    (!name.is_empty()).then(|| name.to_owned())
}

/// The local address of the default route (a UDP socket's connect sends nothing), if any.
fn default_route_ipv4() -> Option<Ipv4Addr> {
    let socket = std::net::UdpSocket::bind((Ipv4Addr::UNSPECIFIED, 0)).ok()?;
    // TEST-NET-1: never answered, but routed like any remote address.
    socket.connect((Ipv4Addr::new(192, 0, 2, 1), 9)).ok()?;
    match socket.local_addr().ok()?.ip() {
        IpAddr::V4(v4) if usable(IpAddr::V4(v4)) => Some(v4),
        _ => None,
    }
}

/// A certificate's SHA-256 fingerprint as browsers show it: uppercase hex, colon-separated.
pub fn fingerprint_sha256(der: &[u8]) -> String {
    let digest = sha2::Sha256::digest(der);
    let hex: Vec<String> = digest.iter().map(|b| format!("{b:02X}")).collect();
    hex.join(":")
}

/// What the dashboard tells about its certificate.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlsInfo {
    /// SHA-256 of the certificate's DER, as browsers show it (`AB:CD:…`).
    pub fingerprint_sha256: String,
    /// The names the certificate covers.
    pub names: Vec<String>,
    pub cert_path: PathBuf,
    /// Made at this start (a browser that trusted an earlier one asks again).
    pub generated: bool,
    /// The host a browser on the LAN should open (for a dashboard on 0.0.0.0 or ::).
    pub lan_host: Option<String>,
}

/// A certificate and key ready to serve.
#[derive(Debug, Clone)]
pub struct TlsIdentity {
    pub info: TlsInfo,
    config: Arc<ServerConfig>,
}

impl TlsIdentity {
    /// The rustls configuration: ring, TLS 1.2 and 1.3, ALPN http/1.1.
    pub fn server_config(&self) -> Arc<ServerConfig> {
        Arc::clone(&self.config)
    }
}

/// The certificate in `dir` for this machine's current names: reused, or made (see the module
/// documentation).
pub fn load_or_generate(dir: &Path) -> Result<TlsIdentity, TlsError> {
    load_or_generate_for(dir, &MachineNames::current())
}

/// Why a persisted certificate is not reused.
#[derive(Debug)]
enum Renewal {
    NonePersisted,
    Unusable(TlsError),
    NotCovered(Vec<San>),
    Expiring { not_after_unix_s: i64 },
}

impl fmt::Display for Renewal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NonePersisted => f.write_str("no certificate and key persisted yet"),
            Self::Unusable(e) => write!(f, "the persisted pair is unusable: {e}"),
            Self::NotCovered(missing) => {
                let missing: Vec<String> = missing.iter().map(San::to_string).collect();
                write!(f, "it does not cover {}", missing.join(", "))
            }
            Self::Expiring { not_after_unix_s } => write!(
                f,
                "it ends at unix time {not_after_unix_s} s, within {RENEW_BEFORE_DAYS} days"
            ),
        }
    }
}

/// Whether a certificate covering `covered` until `not_after_unix_s` still serves `names` at
/// `now_unix_s`: `None` if it does, else why not.
fn renewal(
    covered: &BTreeSet<San>,
    not_after_unix_s: i64,
    names: &MachineNames,
    now_unix_s: i64,
) -> Option<Renewal> {
    let missing = names.missing_from(covered);
    if !missing.is_empty() {
        return Some(Renewal::NotCovered(missing));
    }
    (not_after_unix_s - now_unix_s < RENEW_BEFORE_DAYS * SECONDS_PER_DAY)
        .then_some(Renewal::Expiring { not_after_unix_s })
}

/// Takes group and other permissions off a persisted file or folder that has them (someone
/// copied or restored it): the key is readable by its owner only. A failure is logged; the
/// pair still serves.
fn keep_private(path: &Path, mode: u32) {
    let Ok(meta) = std::fs::metadata(path) else {
        return;
    };
    let had = meta.permissions().mode() & 0o777;
    if had & 0o077 == 0 {
        return;
    }
    match std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode)) {
        Ok(()) => tracing::warn!(
            path = %path.display(),
            had = format!("{had:o}"),
            now = format!("{mode:o}"),
            "TLS files were readable by others: permissions tightened"
        ),
        Err(e) => tracing::warn!(
            path = %path.display(),
            had = format!("{had:o}"),
            error = %e,
            "TLS files are readable by others and could not be tightened"
        ),
    }
}

/// [`load_or_generate`] for given machine names.
pub fn load_or_generate_for(dir: &Path, names: &MachineNames) -> Result<TlsIdentity, TlsError> {
    let cert_path = dir.join(CERT_FILE);
    let key_path = dir.join(KEY_FILE);
    let now = time::OffsetDateTime::now_utc();
    let reason = match read_persisted(&cert_path, &key_path) {
        Ok(None) => Renewal::NonePersisted,
        Err(e) => Renewal::Unusable(e),
        Ok(Some(p)) => match renewal(&p.names, p.not_after_unix_s, names, now.unix_timestamp()) {
            Some(r) => r,
            None => match server_config(p.cert.clone(), p.key) {
                Ok(config) => {
                    keep_private(dir, 0o700);
                    keep_private(&key_path, 0o600);
                    let info = info(&p.cert, &p.names, cert_path, false, names);
                    tracing::info!(
                        dir = %dir.display(),
                        fingerprint_sha256 = %info.fingerprint_sha256,
                        "reusing the persisted TLS certificate"
                    );
                    return Ok(TlsIdentity { info, config });
                }
                Err(e) => Renewal::Unusable(e),
            },
        },
    };
    let Generated {
        cert_pem,
        key_pem,
        cert,
        key,
    } = generate(names, now)?;
    std::fs::DirBuilder::new()
        .recursive(true)
        .mode(0o700)
        .create(dir)
        .map_err(io_error("creating", dir))?;
    write_atomically(&key_path, key_pem.as_bytes(), 0o600)?;
    write_atomically(&cert_path, cert_pem.as_bytes(), 0o644)?;
    let config = server_config(cert.clone(), key)?;
    let covered: BTreeSet<San> = names.all().cloned().collect();
    let info = info(&cert, &covered, cert_path, true, names);
    let missing: Vec<String> = match &reason {
        Renewal::NotCovered(m) => m.iter().map(San::to_string).collect(),
        _ => Vec::new(),
    };
    tracing::info!(
        dir = %dir.display(),
        reason = %reason,
        ?missing,
        fingerprint_sha256 = %info.fingerprint_sha256,
        names = ?info.names,
        "made a new TLS certificate"
    );
    Ok(TlsIdentity { info, config })
}

fn info(
    cert: &CertificateDer<'_>,
    covered: &BTreeSet<San>,
    cert_path: PathBuf,
    generated: bool,
    names: &MachineNames,
) -> TlsInfo {
    TlsInfo {
        fingerprint_sha256: fingerprint_sha256(cert),
        names: covered.iter().map(San::to_string).collect(),
        cert_path,
        generated,
        lan_host: names.lan_host(),
    }
}

/// A persisted pair.
struct Persisted {
    cert: CertificateDer<'static>,
    key: PrivateKeyDer<'static>,
    names: BTreeSet<San>,
    not_after_unix_s: i64,
}

/// The pair in the folder: `None` if neither file is there; an error if one is missing or
/// either is unreadable.
fn read_persisted(cert_path: &Path, key_path: &Path) -> Result<Option<Persisted>, TlsError> {
    if !cert_path.exists() && !key_path.exists() {
        return Ok(None);
    }
    let cert = CertificateDer::from_pem_file(cert_path).map_err(|source| TlsError::Pem {
        what: "certificate",
        path: cert_path.to_owned(),
        source,
    })?;
    let key = PrivateKeyDer::from_pem_file(key_path).map_err(|source| TlsError::Pem {
        what: "private key",
        path: key_path.to_owned(),
        source,
    })?;
    let (names, not_after_unix_s) = certified_names(&cert).map_err(|source| TlsError::Parse {
        path: cert_path.to_owned(),
        source,
    })?;
    Ok(Some(Persisted {
        cert,
        key,
        names,
        not_after_unix_s,
    }))
}

/// The names a certificate covers and the end of its validity (unix seconds).
pub fn certified_names(der: &[u8]) -> Result<(BTreeSet<San>, i64), x509_parser::error::X509Error> {
    use x509_parser::extensions::GeneralName;
    let (_, cert) = x509_parser::parse_x509_certificate(der).map_err(|e| match e {
        x509_parser::nom::Err::Error(e) | x509_parser::nom::Err::Failure(e) => e,
        x509_parser::nom::Err::Incomplete(_) => x509_parser::error::X509Error::InvalidCertificate,
    })?;
    let mut names = BTreeSet::new();
    if let Some(san) = cert.subject_alternative_name()? {
        for name in &san.value.general_names {
            match name {
                GeneralName::DNSName(n) => {
                    names.insert(San::dns(n));
                }
                GeneralName::IPAddress(b) => {
                    if let Ok(v4) = <[u8; 4]>::try_from(*b) {
                        names.insert(San::Ip(IpAddr::from(v4)));
                    } else if let Ok(v6) = <[u8; 16]>::try_from(*b) {
                        names.insert(San::Ip(IpAddr::from(v6)));
                    }
                }
                _ => {}
            }
        }
    }
    Ok((names, cert.validity().not_after.timestamp()))
}

/// A new pair: PEMs to persist and DERs to serve.
struct Generated {
    cert_pem: String,
    key_pem: String,
    cert: CertificateDer<'static>,
    key: PrivateKeyDer<'static>,
}

/// A new self-signed certificate (ECDSA P-256) for `names`.
fn generate(names: &MachineNames, now: time::OffsetDateTime) -> Result<Generated, TlsError> {
    let key = rcgen::KeyPair::generate_for(&rcgen::PKCS_ECDSA_P256_SHA256)?;
    let mut params = rcgen::CertificateParams::default();
    let mut dn = rcgen::DistinguishedName::new();
    let host = names.hostname.as_deref().unwrap_or("localhost");
    dn.push(
        rcgen::DnType::CommonName,
        format!("taco dashboard ({host})"),
    );
    dn.push(rcgen::DnType::OrganizationName, "taco");
    params.distinguished_name = dn;
    params.subject_alt_names = names
        .all()
        .map(|n| match n {
            San::Dns(d) => Ok(rcgen::SanType::DnsName(d.as_str().try_into()?)),
            San::Ip(ip) => Ok(rcgen::SanType::IpAddress(*ip)),
        })
        .collect::<Result<_, rcgen::Error>>()?;
    params.not_before = now - time::Duration::days(1);
    params.not_after = now + time::Duration::days(VALIDITY_DAYS);
    params.key_usages = vec![rcgen::KeyUsagePurpose::DigitalSignature];
    params.extended_key_usages = vec![rcgen::ExtendedKeyUsagePurpose::ServerAuth];
    let cert = params.self_signed(&key)?;
    let key_der = PrivateKeyDer::Pkcs8(PrivatePkcs8KeyDer::from(key.serialize_der()));
    Ok(Generated {
        cert_pem: cert.pem(),
        key_pem: key.serialize_pem(),
        cert: cert.der().clone(),
        key: key_der,
    })
}

/// The server configuration for a certificate and its key (which must match).
fn server_config(
    cert: CertificateDer<'static>,
    key: PrivateKeyDer<'static>,
) -> Result<Arc<ServerConfig>, TlsError> {
    // ring, not aws-lc-rs (minutes of C build). rustls 0.23.48 deprecates ring's provider for
    // lacking post-quantum key exchange; X25519 and the NIST curves are enough on a LAN.
    #[expect(deprecated, reason = "ring on purpose: no aws-lc-rs build")]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let mut config = ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()?
        .with_no_client_auth()
        .with_single_cert(vec![cert], key)?;
    config.alpn_protocols = vec![b"http/1.1".to_vec()];
    Ok(Arc::new(config))
}

/// Writes `bytes` to `path` with `mode`: a temporary file beside it, synced, renamed over it,
/// and the folder synced — a crash leaves the old file or the new one, never half of one.
fn write_atomically(path: &Path, bytes: &[u8], mode: u32) -> Result<(), TlsError> {
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut tmp_name = path.file_name().unwrap_or_default().to_owned();
    tmp_name.push(format!(".{}.tmp", std::process::id()));
    let tmp = dir.join(tmp_name);
    let write = || -> std::io::Result<()> {
        let _ = std::fs::remove_file(&tmp);
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(mode)
            .open(&tmp)?;
        f.set_permissions(std::fs::Permissions::from_mode(mode))?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)?;
        std::fs::File::open(dir)?.sync_all()
    };
    write().map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io_error("writing", path)(e)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ip(s: &str) -> IpAddr {
        s.parse().expect("an address")
    }

    fn names() -> MachineNames {
        MachineNames::from_parts(
            Some("Robot-PC"),
            [
                ip("127.0.0.1"),
                ip("192.168.1.20"),
                ip("169.254.3.4"),
                ip("fe80::1"),
                ip("2001:db8::7"),
                ip("::1"),
            ],
        )
    }

    #[test]
    fn machine_names_hold_hosts_loopback_and_lan_addresses() {
        let n = names();
        let req: Vec<String> = n.required.iter().map(San::to_string).collect();
        assert_eq!(
            req,
            [
                "localhost",
                "robot-pc",
                "robot-pc.local",
                "127.0.0.1",
                "192.168.1.20",
                "::1"
            ]
        );
        assert_eq!(n.optional, BTreeSet::from([San::Ip(ip("2001:db8::7"))]));
        assert_eq!(n.lan_host().as_deref(), Some("192.168.1.20"));
        // A name no certificate can carry is left out; loopback stays.
        let odd = MachineNames::from_parts(Some("my_box"), []);
        assert_eq!(odd.required.len(), 3);
        assert_eq!(odd.lan_host(), None);
        let fqdn = MachineNames::from_parts(Some("arm.lab.example."), []);
        assert!(fqdn.required.contains(&San::dns("arm.lab.example")));
        assert!(fqdn.required.contains(&San::dns("arm.local")));
        assert_eq!(fqdn.lan_host().as_deref(), Some("arm.lab.example"));
    }

    #[test]
    fn a_certificate_is_reused_only_while_it_covers_every_required_name() {
        let n = names();
        let now = 1_000_000_000;
        let year = 365 * SECONDS_PER_DAY;
        let all: BTreeSet<San> = n.all().cloned().collect();
        assert!(renewal(&all, now + year, &n, now).is_none());
        // More names than needed (an old address) is fine; so is a missing IPv6 address.
        let mut extra = n.required.clone();
        extra.insert(San::Ip(ip("10.0.0.9")));
        assert!(renewal(&extra, now + year, &n, now).is_none());
        // DNS names compare without case.
        let mut upper = n.required.clone();
        upper.remove(&San::dns("robot-pc"));
        upper.insert(San::dns("ROBOT-PC"));
        assert!(renewal(&upper, now + year, &n, now).is_none());
        // A new LAN address, or a new host name, is not covered.
        let moved = MachineNames::from_parts(Some("robot-pc"), [ip("192.168.1.21")]);
        match renewal(&all, now + year, &moved, now) {
            Some(Renewal::NotCovered(m)) => assert_eq!(m, [San::Ip(ip("192.168.1.21"))]),
            other => panic!("expected NotCovered, got {other:?}"),
        }
        let renamed = MachineNames::from_parts(Some("arm"), [ip("192.168.1.20")]);
        match renewal(&all, now + year, &renamed, now) {
            Some(Renewal::NotCovered(m)) => {
                assert_eq!(m, [San::dns("arm"), San::dns("arm.local")]);
            }
            other => panic!("expected NotCovered, got {other:?}"),
        }
        // Near its end it is replaced.
        assert!(matches!(
            renewal(&all, now + 29 * SECONDS_PER_DAY, &n, now),
            Some(Renewal::Expiring { .. })
        ));
    }

    #[test]
    fn fingerprints_are_uppercase_colon_separated_hex() {
        let f = fingerprint_sha256(b"abc");
        assert_eq!(
            f,
            "BA:78:16:BF:8F:01:CF:EA:41:41:40:DE:5D:AE:22:23:B0:03:61:A3:96:17:7A:9C:B4:10:FF:61:\
             F2:00:15:AD"
        );
    }

    #[test]
    fn a_generated_certificate_names_loopback_and_the_lan_and_persists_privately() {
        let dir = tempfile::tempdir().expect("tempdir");
        let tls_dir = dir.path().join("tls");
        let n = names();
        let id = load_or_generate_for(&tls_dir, &n).expect("generate");
        assert!(id.info.generated);
        let cert = CertificateDer::from_pem_file(tls_dir.join(CERT_FILE)).expect("cert.pem");
        let (covered, not_after_unix_s) = certified_names(&cert).expect("parse");
        for name in [
            "localhost",
            "127.0.0.1",
            "::1",
            "robot-pc.local",
            "2001:db8::7",
        ] {
            assert!(id.info.names.iter().any(|x| x == name), "{name}");
        }
        assert!(
            covered.contains(&San::Ip(ip("127.0.0.1"))) && covered.contains(&San::dns("localhost"))
        );
        let days =
            (not_after_unix_s - time::OffsetDateTime::now_utc().unix_timestamp()) / SECONDS_PER_DAY;
        assert!(
            (VALIDITY_DAYS - 1..=VALIDITY_DAYS).contains(&days),
            "{days}"
        );
        assert_eq!(id.info.fingerprint_sha256, fingerprint_sha256(&cert));
        let mode = |f: &str| {
            std::fs::metadata(tls_dir.join(f))
                .expect("metadata")
                .permissions()
                .mode()
                & 0o777
        };
        assert_eq!(mode(KEY_FILE), 0o600);
        assert_eq!(mode(CERT_FILE), 0o644);
        let leftovers = std::fs::read_dir(&tls_dir).expect("read_dir").count();
        assert_eq!(leftovers, 2, "only cert.pem and key.pem");
        // Reused as long as it covers the names (a key left readable by others is made
        // private again); replaced when the machine moves.
        std::fs::set_permissions(
            tls_dir.join(KEY_FILE),
            std::fs::Permissions::from_mode(0o644),
        )
        .expect("loosen");
        let again = load_or_generate_for(&tls_dir, &n).expect("reuse");
        assert!(!again.info.generated);
        assert_eq!(mode(KEY_FILE), 0o600);
        assert_eq!(again.info.fingerprint_sha256, id.info.fingerprint_sha256);
        let moved = MachineNames::from_parts(Some("robot-pc"), [ip("10.1.2.3")]);
        let new = load_or_generate_for(&tls_dir, &moved).expect("regenerate");
        assert!(new.info.generated);
        assert_ne!(new.info.fingerprint_sha256, id.info.fingerprint_sha256);
        // A key that does not match the certificate is replaced too.
        let other = tempfile::tempdir().expect("tempdir");
        load_or_generate_for(other.path(), &moved).expect("other pair");
        std::fs::copy(other.path().join(KEY_FILE), tls_dir.join(KEY_FILE)).expect("swap key");
        let fixed = load_or_generate_for(&tls_dir, &moved).expect("regenerate");
        assert!(fixed.info.generated);
    }
}
