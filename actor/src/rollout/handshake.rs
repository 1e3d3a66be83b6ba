//! The actor's side of the handshake: first of all — before it takes any weights, so a policy
//! of another shape is refused by name instead of failing the weight import — the actor sends a
//! [`Hello`] — wire format version, id, image and action sizes, policy variant and shape hash,
//! CODs SHA-256, environment hash — and waits for the learner's answer, sending it again every [`HELLO_AGAIN`]
//! while none comes (a learner that is starting, or an answer lost on the way). Accepted, it
//! acts; refused, it stops with [`RolloutError::Refused`] (a permanent mismatch: the same
//! configuration would be refused again). Between steps it answers the learner's requests: a
//! learner that lost track of the actor (it restarted, or the link was down) asks for a new
//! Hello ([`Command::Announce`]); the actor sends it and takes the learner's current weights,
//! whatever their version (a restarted learner may be behind the actor's, and weights published
//! while the link was down never came).

use super::{ActorLoop, RolloutError};
use pickfleet_transport::wire::{Command, FORMAT_VERSION, Hello, PeerSpec, Role};
use pickfleet_transport::{ActorTransport, TransportError};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How long the actor waits for an answer before it sends its Hello again.
pub const HELLO_AGAIN: Duration = Duration::from_secs(1);
/// After this long without an answer the actor says, once, that it is still waiting.
const WAITING_NOTICE: Duration = Duration::from_secs(10);

/// The host name for Hellos (empty when the system does not say).
fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_string())
        .unwrap_or_default()
}

impl ActorLoop {
    /// This actor's Hello: what its chunks and its policy are made of.
    pub fn hello(&self) -> Hello {
        let env = &self.slots[0].env;
        let obs = env.observation();
        let (map_w, map_h) = env.action_size();
        let net = self.policy.net();
        let spec = net.spec();
        Hello {
            role: Role::Actor,
            id: self.actor_id,
            format_version: FORMAT_VERSION,
            pid: std::process::id(),
            host: host_name(),
            spec: PeerSpec {
                image: (obs.height as u32, obs.width as u32),
                action_map: (map_h as u32, map_w as u32),
                policy_variant: spec.variant.name().to_string(),
                policy_spec_sha256: spec.sha256(),
                cods_sha256: net.cods_hash().to_string(),
                env_sha256: env.config().env_sha256(),
            },
        }
    }

    /// Sends the Hello; a learner that is away (a send timing out) is not an error here: the
    /// Hello is sent again.
    fn send_hello(&self, transport: &mut dyn ActorTransport) -> Result<(), RolloutError> {
        match transport.send_hello(&self.hello()) {
            Ok(()) | Err(TransportError::SendTimeout { .. }) => Ok(()),
            Err(e) => Err(e.into()),
        }
    }

    /// Announces this actor and waits for the learner's answer: `Ok(true)` accepted,
    /// `Ok(false)` stopped first, [`RolloutError::Refused`] refused.
    pub(super) fn handshake(
        &mut self,
        transport: &mut dyn ActorTransport,
        stop: &AtomicBool,
    ) -> Result<bool, RolloutError> {
        let started = Instant::now();
        let mut sent_at: Option<Instant> = None;
        let mut noticed = false;
        while !stop.load(Ordering::Relaxed) {
            if sent_at.is_none_or(|at| at.elapsed() >= HELLO_AGAIN) {
                self.send_hello(transport)?;
                sent_at = Some(Instant::now());
            }
            match transport.recv_control(Duration::from_millis(100))?.map(|c| c.command) {
                Some(Command::Accepted) => {
                    tracing::info!("actor {}: accepted by the learner", self.actor_id);
                    return Ok(true);
                }
                Some(Command::Refused { reason, detail }) => {
                    return Err(RolloutError::Refused { reason, detail });
                }
                Some(Command::Announce) => sent_at = None,
                Some(_) | None => {}
            }
            if !noticed && started.elapsed() >= WAITING_NOTICE {
                noticed = true;
                tracing::warn!(
                    "actor {}: no answer from the learner to its Hello after {:?}; still asking",
                    self.actor_id,
                    WAITING_NOTICE
                );
            }
        }
        Ok(false)
    }

    /// Between steps: handles what the learner sent (does not wait). True when the learner
    /// asked for a new Hello and got it (its recent chunks were dropped).
    pub(super) fn answer_learner(
        &mut self,
        transport: &mut dyn ActorTransport,
    ) -> Result<bool, RolloutError> {
        let mut announced = false;
        while let Some(control) = transport.recv_control(Duration::ZERO)? {
            match control.command {
                Command::Announce if !announced => {
                    tracing::info!(
                        "actor {}: the learner asked for a new Hello; taking its current weights",
                        self.actor_id
                    );
                    self.send_hello(transport)?;
                    self.has_weights = false;
                    announced = true;
                }
                Command::Refused { reason, detail } => {
                    return Err(RolloutError::Refused { reason, detail });
                }
                _ => {}
            }
        }
        Ok(announced)
    }
}
