//! The small messages — hello, heartbeat, control — postcard-encoded whole.
//!
//! The handshake: an actor sends a [`Hello`] on the trajectory stream before its
//! first chunk; the learner answers with a [`Control`] addressed to it, [`Command::Accepted`] or
//! [`Command::Refused`], and asks a peer whose chunks it does not know to announce itself
//! ([`Command::Announce`], e.g. after the learner restarted). What must agree is [`PeerSpec`],
//! compared in one place, [`PeerSpec::mismatch`].
//!
//! In every format version a Hello payload starts with the sender's [`Role`] and id (postcard),
//! so a learner can name — and refuse — a peer that speaks another version
//! ([`super::hello_sender`]).

use serde::{Deserialize, Serialize};

/// Which side of the fleet an endpoint is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Role {
    Learner,
    Actor,
}

/// What an actor's data depends on: the learner takes chunks only from actors whose spec
/// equals its own.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PeerSpec {
    /// Camera image `(height, width)` of the chunks (RGB and depth).
    pub image: (u32, u32),
    /// Action map `(height, width)` (valid mask, action pixels).
    pub action_map: (u32, u32),
    /// Policy variant (`cods_depth`, …).
    pub policy_variant: String,
    /// SHA-256 of everything that fixes the policy's parameter shapes.
    pub policy_spec_sha256: String,
    /// SHA-256 of the frozen CODs weights file (empty without a CODs stream).
    pub cods_sha256: String,
    /// SHA-256 of every setting that changes what an environment step means (the `[sim]`
    /// section: `SimConfig::env_sha256`).
    pub env_sha256: String,
}

/// Why a [`PeerSpec`] (or a format version) does not fit: a short stable label (the metric's
/// `reason`) and a line naming both values.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mismatch {
    pub reason: &'static str,
    pub detail: String,
}

impl PeerSpec {
    /// How `self` (the peer's) differs from `expected` (the learner's), first difference only;
    /// `None` when they agree.
    pub fn mismatch(&self, expected: &PeerSpec) -> Option<Mismatch> {
        let differ = |reason: &'static str, what: &str, got: String, want: String| {
            Some(Mismatch {
                reason,
                detail: format!("{what} is {got} here, the learner's is {want}"),
            })
        };
        let size = |(h, w): (u32, u32)| format!("{h}×{w}");
        if self.image != expected.image {
            return differ(
                "image_size",
                "the camera image (sim.camera.resolution)",
                size(self.image),
                size(expected.image),
            );
        }
        if self.action_map != expected.action_map {
            return differ(
                "action_size",
                "the action map (sim.camera.action_stride)",
                size(self.action_map),
                size(expected.action_map),
            );
        }
        if self.policy_variant != expected.policy_variant {
            return differ(
                "policy",
                "policy.variant",
                self.policy_variant.clone(),
                expected.policy_variant.clone(),
            );
        }
        if self.policy_spec_sha256 != expected.policy_spec_sha256 {
            return differ(
                "policy",
                "the policy's shape ([policy], [cods.net]; SHA-256)",
                short(&self.policy_spec_sha256),
                short(&expected.policy_spec_sha256),
            );
        }
        if self.cods_sha256 != expected.cods_sha256 {
            return differ(
                "cods",
                "the CODs weights file (policy.cods_weights; SHA-256)",
                short(&self.cods_sha256),
                short(&expected.cods_sha256),
            );
        }
        if self.env_sha256 != expected.env_sha256 {
            return differ(
                "env",
                "the environment ([sim]: objects, physics, grasp, suction, arm, camera, reward, \
                 texture; SHA-256)",
                short(&self.env_sha256),
                short(&expected.env_sha256),
            );
        }
        None
    }
}

/// The first 12 hex digits of a hash (enough to tell two apart in a message).
fn short(hash: &str) -> String {
    if hash.is_empty() { "none".into() } else { hash.chars().take(12).collect() }
}

/// An endpoint introducing itself. `role` and `id` come first in every format version.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Hello {
    pub role: Role,
    /// The actor id (0 for the learner).
    pub id: u32,
    /// The wire format version the sender speaks ([`super::FORMAT_VERSION`] of its build).
    pub format_version: u16,
    pub pid: u32,
    pub host: String,
    /// What the sender's data depends on.
    pub spec: PeerSpec,
}

/// An endpoint saying it is alive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Heartbeat {
    pub role: Role,
    pub id: u32,
    /// Increments with every heartbeat of this endpoint.
    pub seq: u64,
}

/// A learner-to-actor message, addressed to one actor.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Control {
    /// The actor it is for.
    pub to: u32,
    pub command: Command,
}

/// What the learner tells an actor.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum Command {
    /// Stop stepping and send nothing until [`Command::Resume`].
    Pause,
    Resume,
    /// Finish the current chunk, then exit.
    Stop,
    /// The actor's Hello fits: its chunks are taken.
    Accepted,
    /// The actor's Hello does not fit (a permanent mismatch: it must not retry with the same
    /// configuration). `reason` is the metric label, `detail` says what differs.
    Refused {
        reason: String,
        detail: String,
    },
    /// The learner got chunks from this actor without a Hello it knows (it restarted, or the
    /// Hello was lost): send one.
    Announce,
}
