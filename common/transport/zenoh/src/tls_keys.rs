//! TLS key updates on demand. zenoh's TLS link builds its rustls configs on the process's
//! default crypto provider, installing ring's only when none is installed yet. Before the first
//! TLS session of a process this module installs ring's provider itself, its TLS 1.3 cipher
//! suites' confidentiality limit lowered to `transport.zenoh.tls.key_update_records`: a link
//! that has sent that many records with one key sends a KeyUpdate and goes on with new keys
//! (rustls does this by itself at the limit), so key updates happen under test loads instead of
//! after 2²⁴ records. Every suite's AEAD counts the encrypters it makes
//! ([`tls_encrypters_made`]): two per link (handshake and application keys) and one per key
//! update sent, which is how a test sees that updates happened.

use rustls::crypto::cipher::{AeadKey, Iv, MessageDecrypter, MessageEncrypter, Tls13AeadAlgorithm};
use rustls::crypto::{CryptoProvider, ring};
use rustls::{
    CipherSuiteCommon, ConnectionTrafficSecrets, SupportedCipherSuite, Tls13CipherSuite,
    crypto::cipher::UnsupportedOperationError,
};
use std::sync::Once;
use std::sync::atomic::{AtomicU64, Ordering};

static ENCRYPTERS: AtomicU64 = AtomicU64::new(0);

/// TLS 1.3 encrypters made in this process so far: two per link, one per key update sent.
pub fn tls_encrypters_made() -> u64 {
    ENCRYPTERS.load(Ordering::Relaxed)
}

/// An AEAD that counts the encrypters it makes.
struct Counted(&'static dyn Tls13AeadAlgorithm);

impl Tls13AeadAlgorithm for Counted {
    fn encrypter(&self, key: AeadKey, iv: Iv) -> Box<dyn MessageEncrypter> {
        ENCRYPTERS.fetch_add(1, Ordering::Relaxed);
        self.0.encrypter(key, iv)
    }

    fn decrypter(&self, key: AeadKey, iv: Iv) -> Box<dyn MessageDecrypter> {
        self.0.decrypter(key, iv)
    }

    fn key_len(&self) -> usize {
        self.0.key_len()
    }

    fn extract_keys(
        &self,
        key: AeadKey,
        iv: Iv,
    ) -> Result<ConnectionTrafficSecrets, UnsupportedOperationError> {
        self.0.extract_keys(key, iv)
    }

    fn fips(&self) -> bool {
        self.0.fips()
    }
}

/// Installs the process's provider once (see the module docs); `records` 0 keeps rustls's
/// limits. A provider installed before (by another library) is left as it is.
pub(crate) fn install(records: u64) {
    static INSTALL: Once = Once::new();
    INSTALL.call_once(|| {
        // ring is what zenoh's TLS link installs itself (rustls deprecates it for lacking
        // post-quantum key exchange; the link offers no other).
        #[allow(deprecated)]
        let mut provider = ring::default_provider();
        provider.cipher_suites = provider
            .cipher_suites
            .into_iter()
            .map(|suite| match suite {
                SupportedCipherSuite::Tls13(s) => {
                    let limit = if records == 0 { s.common.confidentiality_limit } else { records };
                    // Leaked once per suite and process: rustls takes suites as `'static`.
                    let counted: &'static Counted = Box::leak(Box::new(Counted(s.aead_alg)));
                    let suite: &'static Tls13CipherSuite = Box::leak(Box::new(Tls13CipherSuite {
                        common: CipherSuiteCommon { confidentiality_limit: limit, ..s.common },
                        aead_alg: counted,
                        ..*s
                    }));
                    SupportedCipherSuite::Tls13(suite)
                }
                other => other,
            })
            .collect();
        if CryptoProvider::install_default(provider).is_err() {
            tracing::warn!(
                "zenoh TLS: a crypto provider was installed before pickfleet's; \
                 transport.zenoh.tls.key_update_records has no effect"
            );
        }
    });
}
