//! `pickfleet launch`: the fleet supervisor. It starts the learner and N actors as child
//! processes of this binary, reaps them, restarts a crashed one with exponential backoff (a
//! restarted learner resumes from its newest checkpoint), and on Ctrl-C (SIGINT) or SIGTERM
//! stops the actors and evaluators first, then the learner (which checkpoints), and waits.
//! While it runs, [`status`] prints a status line read from the processes' own metrics. With
//! `--role` ([`host`]) it runs one host's part of a fleet spread over machines.

mod host;
mod status;
pub mod step_shares;
mod supervisor;

pub use host::{HostPlan, Role, RoleFlags};
pub use status::{Status, StatusReporter};
pub use supervisor::{Backoff, ChildSpec, Outcome, Supervisor};
