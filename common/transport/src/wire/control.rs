//! The small messages — hello, heartbeat, control — postcard-encoded whole.

use serde::{Deserialize, Serialize};

/// Which side of the fleet an endpoint is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Role {
    Learner,
    Actor,
}

/// An endpoint introducing itself.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Hello {
    pub role: Role,
    /// The actor id (0 for the learner).
    pub id: u32,
    pub pid: u32,
    pub host: String,
}

/// An endpoint saying it is alive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Heartbeat {
    pub role: Role,
    pub id: u32,
    /// Increments with every heartbeat of this endpoint.
    pub seq: u64,
}

/// A learner-to-actor command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Control {
    /// Stop stepping and send nothing until [`Control::Resume`].
    Pause,
    Resume,
    /// Finish the current chunk, then exit.
    Stop,
}
