//! `pickfleet certs`: the fleet's private certificate authority and the per-process
//! certificates that zenoh's mutual TLS (`[transport.zenoh.tls]`) and the access-control list
//! read. A certificate's common name says what its holder is: `learner`, `actor-N`,
//! `evaluator-N`, `router`.
//!
//! - `certs init --dir D` writes `D/ca.pem` and `D/ca.key` (a new CA; refuses to overwrite);
//! - `certs issue NAME --dir D [--host H]…` writes `D/NAME.pem` and `D/NAME.key`, signed by the
//!   CA, valid for the hosts given (DNS names or IP addresses the others dial it by);
//! - `certs router-config --dir D --actors N` prints a `zenohd` config: TLS with `router.pem`,
//!   and the fleet's access-control list enforced by the router, the learner trusted.
//!
//! Private keys are written with mode 0600.

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use std::io::Write;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use time::{Duration, OffsetDateTime};

#[derive(Debug, Args)]
pub struct CertsCmd {
    #[command(subcommand)]
    action: CertsAction,
}

#[derive(Debug, Subcommand)]
enum CertsAction {
    /// Make the fleet's certificate authority: DIR/ca.pem (give it to every host) and
    /// DIR/ca.key (keep it on the machine that issues certificates).
    Init {
        /// Folder of the CA and the certificates.
        #[arg(long, default_value = "certs")]
        dir: PathBuf,
        /// Days the CA is valid.
        #[arg(long, default_value_t = 3650)]
        days: u32,
    },
    /// Issue DIR/NAME.pem and DIR/NAME.key, signed by the CA in DIR. NAME is the holder's role:
    /// `learner`, `actor-N`, `evaluator-N` or `router` (the access-control list keys on it).
    Issue {
        /// The common name: `learner`, `actor-N`, `evaluator-N`, `router`, …
        name: String,
        /// Folder of the CA and the certificates.
        #[arg(long, default_value = "certs")]
        dir: PathBuf,
        /// A DNS name or IP address others reach this process by (repeatable); a dialing peer
        /// checks it (`transport.zenoh.tls.verify_name`). Default: NAME only.
        #[arg(long = "host")]
        hosts: Vec<String>,
        /// Days the certificate is valid.
        #[arg(long, default_value_t = 365)]
        days: u32,
    },
    /// Print a zenohd config (JSON5) for a TLS fleet through a router: it listens on LISTEN with
    /// DIR/router.pem, admits only certificates of the CA, and enforces the fleet's
    /// access-control list (actors and evaluators as the learner would; `learner` trusted).
    RouterConfig {
        /// Folder of the CA and of router.pem / router.key (`certs issue router --host …`).
        #[arg(long, default_value = "certs")]
        dir: PathBuf,
        /// Actor ids the list admits: 0 .. N-1 (`transport.max_actors`).
        #[arg(long, default_value_t = 16)]
        actors: u32,
        /// The fleet's `transport.zenoh.key_prefix`.
        #[arg(long, default_value = "pickfleet")]
        key_prefix: String,
        /// The router's endpoint.
        #[arg(long, default_value = "tls/0.0.0.0:7447")]
        listen: String,
    },
}

impl CertsCmd {
    pub fn run(self) -> Result<()> {
        match self.action {
            CertsAction::Init { dir, days } => init(&dir, days),
            CertsAction::Issue { name, dir, hosts, days } => issue(&dir, &name, &hosts, days),
            CertsAction::RouterConfig { dir, actors, key_prefix, listen } => {
                println!("{}", router_config(&dir, actors, &key_prefix, &listen)?);
                Ok(())
            }
        }
    }
}

fn validity(days: u32) -> Result<(OffsetDateTime, OffsetDateTime)> {
    anyhow::ensure!(days >= 1, "--days must be at least 1");
    let now = OffsetDateTime::now_utc();
    // An hour back, so a host whose clock is a little behind accepts it at once.
    Ok((now - Duration::hours(1), now + Duration::days(i64::from(days))))
}

/// Writes `contents` to a new file (never over an existing one), with `mode`.
fn write_new(path: &Path, contents: &str, mode: u32) -> Result<()> {
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(path)
        .with_context(|| {
        format!("writing {} (an existing file is never overwritten)", path.display())
    })?;
    file.write_all(contents.as_bytes()).with_context(|| format!("writing {}", path.display()))
}

fn init(dir: &Path, days: u32) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let (ca_pem, ca_key) = (dir.join("ca.pem"), dir.join("ca.key"));
    for path in [&ca_pem, &ca_key] {
        if path.exists() {
            bail!("{} exists: this folder already has a CA", path.display());
        }
    }
    let mut params = CertificateParams::new(Vec::<String>::new())?;
    params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    params.distinguished_name.push(DnType::CommonName, "pickfleet fleet CA");
    params.key_usages = vec![
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::CrlSign,
        KeyUsagePurpose::DigitalSignature,
    ];
    (params.not_before, params.not_after) = validity(days)?;
    let key = KeyPair::generate()?;
    let cert = params.self_signed(&key)?;
    write_new(&ca_key, &key.serialize_pem(), 0o600)?;
    write_new(&ca_pem, &cert.pem(), 0o644)?;
    eprintln!("wrote {} and {}", ca_pem.display(), ca_key.display());
    Ok(())
}

fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 63
        && name.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '-')
        && !name.starts_with('-')
        && !name.ends_with('-')
}

fn issue(dir: &Path, name: &str, hosts: &[String], days: u32) -> Result<()> {
    if !valid_name(name) {
        bail!(
            "certificate name `{name}`: use lowercase letters, digits and inner `-` (e.g. actor-3)"
        );
    }
    let (ca_pem, ca_key) = (dir.join("ca.pem"), dir.join("ca.key"));
    let read = |path: &Path| {
        std::fs::read_to_string(path).with_context(|| {
            format!(
                "reading {} (make a CA with `pickfleet certs init --dir {}`)",
                path.display(),
                dir.display()
            )
        })
    };
    let signing_key = KeyPair::from_pem(&read(&ca_key)?)
        .with_context(|| format!("{} is not a PEM private key", ca_key.display()))?;
    let issuer = Issuer::from_ca_cert_pem(&read(&ca_pem)?, signing_key)
        .with_context(|| format!("{} is not a PEM CA certificate", ca_pem.display()))?;
    let mut names = vec![name.to_string()];
    names.extend(hosts.iter().cloned());
    let mut params = CertificateParams::new(names.clone())
        .with_context(|| format!("the host names {names:?}"))?;
    params.distinguished_name.push(DnType::CommonName, name);
    params.use_authority_key_identifier_extension = true;
    params.key_usages = vec![KeyUsagePurpose::DigitalSignature, KeyUsagePurpose::KeyEncipherment];
    // Every process both listens and dials (zenoh peers): server and client use.
    params.extended_key_usages =
        vec![ExtendedKeyUsagePurpose::ServerAuth, ExtendedKeyUsagePurpose::ClientAuth];
    (params.not_before, params.not_after) = validity(days)?;
    let key = KeyPair::generate()?;
    let cert = params.signed_by(&key, &issuer)?;
    let (pem, key_path) = (dir.join(format!("{name}.pem")), dir.join(format!("{name}.key")));
    write_new(&key_path, &key.serialize_pem(), 0o600)?;
    write_new(&pem, &cert.pem(), 0o644)?;
    eprintln!("wrote {} and {} (CN {name}, hosts {names:?})", pem.display(), key_path.display());
    Ok(())
}

fn router_config(dir: &Path, actors: u32, key_prefix: &str, listen: &str) -> Result<String> {
    anyhow::ensure!(listen.starts_with("tls/"), "--listen `{listen}` must be a tls/ endpoint");
    anyhow::ensure!((1..=1024).contains(&actors), "--actors must be 1 to 1024");
    let path = |file: &str| dir.join(file).display().to_string();
    let config = serde_json::json!({
        "mode": "router",
        "listen": { "endpoints": [listen] },
        "scouting": { "multicast": { "enabled": false } },
        "transport": { "link": {
            "rx": { "buffer_size": 16_777_216 },
            "tls": {
                "root_ca_certificate": path("ca.pem"),
                "listen_certificate": path("router.pem"),
                "listen_private_key": path("router.key"),
                "enable_mtls": true,
            },
        } },
        "access_control":
            pickfleet_transport_zenoh::fleet_access_control(key_prefix, actors, &["learner"]),
    });
    Ok(serde_json::to_string_pretty(&config)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn certificate_names_are_dns_labels() {
        for good in ["learner", "actor-0", "evaluator-3", "router"] {
            assert!(valid_name(good), "{good}");
        }
        for bad in ["", "Actor-0", "actor_0", "-x", "x-", "a/b", "actor 1"] {
            assert!(!valid_name(bad), "{bad}");
        }
    }

    #[test]
    fn init_then_issue_writes_a_ca_and_a_signed_certificate_and_never_overwrites() {
        let dir = tempfile::tempdir().unwrap();
        init(dir.path(), 10).unwrap();
        assert!(init(dir.path(), 10).is_err(), "a second init must refuse");
        issue(dir.path(), "actor-0", &["10.0.0.2".into(), "host-b".into()], 10).unwrap();
        let pem = std::fs::read_to_string(dir.path().join("actor-0.pem")).unwrap();
        assert!(pem.starts_with("-----BEGIN CERTIFICATE-----"), "{pem}");
        let mode = std::fs::metadata(dir.path().join("actor-0.key")).unwrap();
        assert_eq!(std::os::unix::fs::PermissionsExt::mode(&mode.permissions()) & 0o777, 0o600);
        assert!(issue(dir.path(), "actor-0", &[], 10).is_err(), "no overwrite");
        let err = issue(&dir.path().join("none"), "actor-1", &[], 10).unwrap_err();
        assert!(format!("{err:#}").contains("certs init"), "{err:#}");
    }

    #[test]
    fn the_router_config_is_a_zenoh_config_with_the_fleet_list() {
        let dir = Path::new("certs");
        let text = router_config(dir, 2, "pickfleet", "tls/0.0.0.0:7447").unwrap();
        let value: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(value["access_control"]["default_permission"], "deny");
        assert!(router_config(dir, 2, "pickfleet", "tcp/0.0.0.0:7447").is_err());
    }
}
