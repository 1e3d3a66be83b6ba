//! `[transport]`: which backend carries trajectories and weights, and how each is sized.

use crate::InvalidValue;
use serde::{Deserialize, Serialize};

/// The transport backend.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TransportBackend {
    /// In-process channels (one process: tests, `pickfleet train`).
    Mem,
    /// iceoryx2 shared memory (one machine, zero-copy).
    Shm,
    /// zenoh (across machines).
    Zenoh,
}

/// `[transport]`: how the learner and the actors exchange trajectories and weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TransportConfig {
    /// Backend used by `launch`, `learner` and `actor`: `mem`, `shm` or `zenoh`. Default `shm`.
    pub backend: TransportBackend,
    /// Most actors one learner serves (sizes the shm services); the learner refuses actor ids
    /// from here up. Default 16.
    pub max_actors: usize,
    /// Largest trajectory frame in bytes (16 steps of 128² RGB-D ≈ 1.9 MB); also what the zenoh
    /// learner receives (larger frames are refused before decoding). Default 4194304.
    pub max_trajectory_bytes: usize,
    /// Largest weights frame in bytes. Default 134217728 (128 MiB).
    pub max_weights_bytes: usize,
    /// Trajectory chunks buffered at the learner per actor before senders block. Default 8.
    pub trajectory_queue: usize,
    /// How long a send may block under back-pressure before it fails, in ms. Default 30000.
    pub send_timeout_ms: u64,
    /// `[transport.shm]`: the iceoryx2 backend.
    pub shm: ShmConfig,
    /// `[transport.zenoh]`: the zenoh backend.
    pub zenoh: ZenohConfig,
}

impl TransportConfig {
    /// Refuses a backend that `process` (a process of its own, e.g. `pickfleet learner`) can
    /// never reach its peers with: `mem` joins only endpoints inside one process, so a learner,
    /// actor or evaluator started on it would wait forever.
    pub fn check_cross_process(&self, process: &str) -> Result<(), crate::ConfigError> {
        if self.backend != TransportBackend::Mem {
            return Ok(());
        }
        Err(crate::ConfigError::Unusable {
            key: "transport.backend".into(),
            value: "\"mem\"".into(),
            process: process.into(),
            reason: "mem is in-process only (its peers would never reach it); use shm or zenoh, \
                     or `pickfleet train` for one process"
                .into(),
        })
    }
}

impl Default for TransportConfig {
    fn default() -> Self {
        Self {
            backend: TransportBackend::Shm,
            max_actors: 16,
            max_trajectory_bytes: 4 << 20,
            max_weights_bytes: 128 << 20,
            trajectory_queue: 8,
            send_timeout_ms: 30_000,
            shm: ShmConfig::default(),
            zenoh: ZenohConfig::default(),
        }
    }
}

/// `[transport.shm]`: iceoryx2 services on this machine.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ShmConfig {
    /// Prefix of every service and node name, so two fleets on one machine do not collide.
    /// Default `pickfleet`.
    pub service_prefix: String,
    /// How often the learner looks for joined and dead actors, in ms. Default 100.
    pub liveness_poll_ms: u64,
}

impl Default for ShmConfig {
    fn default() -> Self {
        Self { service_prefix: "pickfleet".into(), liveness_poll_ms: 100 }
    }
}

/// zenoh session mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ZenohMode {
    Peer,
    Client,
    Router,
}

/// `[transport.zenoh]`: the zenoh session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ZenohConfig {
    /// `peer`, `client` (via a `zenohd` router) or `router`. Default `peer`.
    pub mode: ZenohMode,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447`. Default `[]` (zenoh's own default).
    pub listen: Vec<String>,
    /// Endpoints to connect to, e.g. `tcp/10.0.0.1:7447`. Default `[]`.
    pub connect: Vec<String>,
    /// Multicast scouting (finds peers on the LAN by itself). Default false.
    pub multicast_scouting: bool,
    /// Receive buffer of each link in bytes (large messages arrive in fewer reads).
    /// Default 16777216.
    pub rx_buffer_size: usize,
    /// Prefix of every key expression, so two fleets on one network do not collide.
    /// Default `pickfleet`.
    pub key_prefix: String,
    /// A process whose session has found no peer or router this many seconds after it opened
    /// warns once, naming the endpoints it tried and the keys that set them (and exports
    /// `pickfleet_transport_no_peer` = 1 until one shows up); 0 = never. Default 20.
    pub no_peer_warn_secs: u64,
    /// `[transport.zenoh.tls]`: mutual TLS and the learner's access control. Default off.
    pub tls: ZenohTlsConfig,
}

/// `[transport.zenoh.tls]`: mutual TLS between every process of the fleet (`pickfleet certs`
/// makes the files). With the three paths set, every endpoint must be `tls/…`: a peer is
/// admitted only with a certificate the fleet's CA signed, and plain TCP is refused.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ZenohTlsConfig {
    /// PEM file of the fleet's CA (`pickfleet certs init`). Default `""` (no TLS).
    pub root_ca: String,
    /// PEM file of this process's certificate, signed by the CA (`pickfleet certs issue`);
    /// `{name}` stands for the process's name (`learner`, `actor-N`, `evaluator-N`), so one
    /// config serves a whole fleet: `certs/{name}.pem`. Default `""`.
    pub certificate: String,
    /// PEM file of its private key (`{name}` as above). Default `""`.
    pub private_key: String,
    /// A connecting process checks that the certificate it is shown names the host of the
    /// endpoint it dials (`certs issue --host`). Default true.
    pub verify_name: bool,
    /// The learner lets each peer do only what its certificate's common name allows:
    /// `actor-N` puts trajectories and Hello on `traj/N` only, declares `alive/actor/N`,
    /// subscribes to and queries `weights` and subscribes to `control/N`; `evaluator-N` the
    /// same with `alive/evaluator/N`; everything else is denied. Default true.
    pub access_control: bool,
    /// A TLS 1.3 link updates its keys (a KeyUpdate message) after this many records sent
    /// with one key (a record carries up to 16 KiB); 0 leaves rustls's own limit (2²⁴ records
    /// for AES-GCM, far beyond any test). Set for the whole process by its first TLS session.
    /// Default 0.
    pub key_update_records: u64,
}

impl Default for ZenohTlsConfig {
    fn default() -> Self {
        Self {
            root_ca: String::new(),
            certificate: String::new(),
            private_key: String::new(),
            verify_name: true,
            access_control: true,
            key_update_records: 0,
        }
    }
}

impl ZenohTlsConfig {
    /// Whether TLS is configured (all three files named).
    pub fn enabled(&self) -> bool {
        !self.root_ca.is_empty()
    }

    /// Checks that the files are named together; the key is relative to `[transport]`.
    fn validate(&self) -> Result<(), InvalidValue> {
        let named = [
            ("zenoh.tls.root_ca", &self.root_ca),
            ("zenoh.tls.certificate", &self.certificate),
            ("zenoh.tls.private_key", &self.private_key),
        ];
        let set = named.iter().filter(|(_, v)| !v.is_empty()).count();
        if set != 0 && set != named.len() {
            let (key, _) = named.iter().find(|(_, v)| v.is_empty()).expect("one is empty");
            return Err(InvalidValue::new(
                *key,
                "must be set: TLS needs root_ca, certificate and private_key together",
            ));
        }
        Ok(())
    }
}

impl Default for ZenohConfig {
    fn default() -> Self {
        Self {
            mode: ZenohMode::Peer,
            listen: Vec::new(),
            connect: Vec::new(),
            multicast_scouting: false,
            rx_buffer_size: 16 << 20,
            key_prefix: "pickfleet".into(),
            no_peer_warn_secs: 20,
            tls: ZenohTlsConfig::default(),
        }
    }
}

fn name_part(key: &str, value: &str) -> Result<(), InvalidValue> {
    let ok = !value.is_empty()
        && value.chars().all(|c| c.is_ascii_alphanumeric() || "-_/".contains(c))
        && !value.starts_with('/')
        && !value.ends_with('/')
        && !value.contains("//");
    if ok {
        Ok(())
    } else {
        Err(InvalidValue::new(
            key,
            format!("`{value}` must be non-empty ASCII letters, digits, `-`, `_` and inner `/`"),
        ))
    }
}

impl TransportConfig {
    /// Checks ranges; the key is relative to `[transport]`.
    pub fn validate(&self) -> Result<(), InvalidValue> {
        if !(1..=1024).contains(&self.max_actors) {
            return Err(InvalidValue::new("max_actors", "must be between 1 and 1024"));
        }
        if !(4096..=(1 << 30)).contains(&self.max_trajectory_bytes) {
            return Err(InvalidValue::new("max_trajectory_bytes", "must be 4 KiB to 1 GiB"));
        }
        if !(4096..=(4 << 30)).contains(&self.max_weights_bytes) {
            return Err(InvalidValue::new("max_weights_bytes", "must be 4 KiB to 4 GiB"));
        }
        if !(1..=1024).contains(&self.trajectory_queue) {
            return Err(InvalidValue::new("trajectory_queue", "must be between 1 and 1024"));
        }
        if self.send_timeout_ms == 0 {
            return Err(InvalidValue::new("send_timeout_ms", "must be at least 1"));
        }
        name_part("shm.service_prefix", &self.shm.service_prefix)?;
        if !(1..=60_000).contains(&self.shm.liveness_poll_ms) {
            return Err(InvalidValue::new("shm.liveness_poll_ms", "must be 1 to 60000"));
        }
        name_part("zenoh.key_prefix", &self.zenoh.key_prefix)?;
        if !(65_535..=(1 << 30)).contains(&self.zenoh.rx_buffer_size) {
            return Err(InvalidValue::new("zenoh.rx_buffer_size", "must be 65535 to 1 GiB"));
        }
        if self.zenoh.no_peer_warn_secs > 86_400 {
            return Err(InvalidValue::new("zenoh.no_peer_warn_secs", "must be 0 to 86400 (a day)"));
        }
        for (key, list) in
            [("zenoh.listen", &self.zenoh.listen), ("zenoh.connect", &self.zenoh.connect)]
        {
            for endpoint in list.iter() {
                let Some((proto, addr)) = endpoint.split_once('/') else {
                    return Err(InvalidValue::new(
                        key,
                        format!("`{endpoint}` is not a zenoh endpoint like `tcp/127.0.0.1:7447`"),
                    ));
                };
                if proto.is_empty() || addr.is_empty() {
                    return Err(InvalidValue::new(
                        key,
                        format!("`{endpoint}` lacks a protocol or address"),
                    ));
                }
                let tls = self.zenoh.tls.enabled();
                if tls && proto != "tls" {
                    return Err(InvalidValue::new(
                        key,
                        format!("`{endpoint}` is not `tls/…`, but zenoh.tls is configured"),
                    ));
                }
                if !tls && proto == "tls" {
                    return Err(InvalidValue::new(
                        key,
                        format!(
                            "`{endpoint}` needs zenoh.tls.root_ca, certificate and private_key"
                        ),
                    ));
                }
            }
        }
        self.zenoh.tls.validate()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_bad_values_name_their_key() {
        TransportConfig::default().validate().unwrap();
        let mut c = TransportConfig::default();
        c.shm.service_prefix = "bad name".into();
        assert_eq!(c.validate().unwrap_err().key, "shm.service_prefix");
        let mut c = TransportConfig::default();
        c.zenoh.connect = vec!["127.0.0.1:7447".into()];
        assert_eq!(c.validate().unwrap_err().key, "zenoh.connect");
        let c = TransportConfig { max_actors: 0, ..TransportConfig::default() };
        assert_eq!(c.validate().unwrap_err().key, "max_actors");
    }

    #[test]
    fn tls_needs_its_three_files_and_tls_endpoints_only() {
        let mut c = TransportConfig::default();
        c.zenoh.tls.root_ca = "certs/ca.pem".into();
        assert_eq!(c.validate().unwrap_err().key, "zenoh.tls.certificate");
        c.zenoh.tls.certificate = "certs/learner.pem".into();
        c.zenoh.tls.private_key = "certs/learner.key".into();
        c.validate().unwrap();
        c.zenoh.listen = vec!["tcp/0.0.0.0:7447".into()];
        let err = c.validate().unwrap_err();
        assert_eq!(err.key, "zenoh.listen");
        assert!(err.reason.contains("tls/"), "{}", err.reason);
        c.zenoh.listen = vec!["tls/0.0.0.0:7447".into()];
        c.validate().unwrap();
        let mut plain = TransportConfig::default();
        plain.zenoh.connect = vec!["tls/10.0.0.1:7447".into()];
        assert_eq!(plain.validate().unwrap_err().key, "zenoh.connect");
    }
}
