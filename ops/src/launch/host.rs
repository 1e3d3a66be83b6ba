//! [`HostPlan`]: which part of a fleet one `pickfleet launch` runs (`--role`), and the one place
//! where the role flags are checked against each other and against the configuration. `all`
//! (the default) is the whole fleet on this machine; a fleet over machines runs `--role learner`
//! on one host and `--role actors --actors N --first-id K --connect ENDPOINT` on each of the
//! others (zenoh only: shared memory does not cross machines). Everything is refused before
//! anything starts, with a message naming the flag.

use crate::launch::ChildSpec;
use clap::ValueEnum;
use pickfleet_config::{Config, TransportBackend};
use std::ffi::OsString;
use std::ops::Range;

/// What this host's `launch` runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ValueEnum)]
pub enum Role {
    /// The learner, `fleet.actors` actors and `fleet.evaluators` evaluators (one machine).
    #[default]
    All,
    /// The learner alone (the learner host of a fleet over machines).
    Learner,
    /// `fleet.actors` actors and no learner (an actor host; zenoh).
    Actors,
}

impl Role {
    fn flag(self) -> &'static str {
        match self {
            Role::All => "--role all",
            Role::Learner => "--role learner",
            Role::Actors => "--role actors",
        }
    }
}

/// The role flags of `launch` as given (None / empty: not given).
#[derive(Debug, Clone, Default)]
pub struct RoleFlags {
    pub role: Role,
    pub actors: Option<usize>,
    pub first_id: Option<u32>,
    pub connect: Vec<String>,
    pub resume: bool,
}

/// A refused combination of flags or settings.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct RoleError(String);

/// This host's part of the fleet, checked.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct HostPlan {
    pub role: Role,
    /// The id of this host's first actor (`--first-id`).
    pub first_id: u32,
}

impl HostPlan {
    /// The plan the flags ask for, or why they do not go together.
    pub fn from_flags(flags: &RoleFlags) -> Result<Self, RoleError> {
        let refuse = |flag: &str, why: &str| {
            Err(RoleError(format!("{flag} does not go with {}: {why}", flags.role.flag())))
        };
        match flags.role {
            Role::Learner if !flags.connect.is_empty() => {
                return refuse(
                    "--connect",
                    "the learner listens (transport.zenoh.listen) and the actors connect to it",
                );
            }
            Role::Learner if flags.actors.is_some() => {
                return refuse("--actors", "the learner host runs no actors");
            }
            Role::Learner | Role::All if flags.first_id.is_some() => {
                return refuse("--first-id", "it numbers the actors of an actor host");
            }
            Role::All if !flags.connect.is_empty() => {
                return refuse(
                    "--connect",
                    "it points an actor host at the learner's host (set transport.zenoh.connect to change where a one-machine fleet connects)",
                );
            }
            Role::Actors if flags.resume => {
                return refuse(
                    "--resume",
                    "resuming is the learner's (run it with --role learner)",
                );
            }
            _ => {}
        }
        Ok(Self { role: flags.role, first_id: flags.first_id.unwrap_or(0) })
    }

    /// The `--set` overrides the flags stand for (applied after the user's own).
    pub fn overrides(flags: &RoleFlags) -> Vec<String> {
        let mut overrides = Vec::new();
        if let Some(actors) = flags.actors {
            overrides.push(format!("fleet.actors={actors}"));
        }
        if !flags.connect.is_empty() {
            let quoted: Vec<String> = flags.connect.iter().map(|e| format!("{e:?}")).collect();
            overrides.push(format!("transport.zenoh.connect=[{}]", quoted.join(",")));
        }
        overrides
    }

    /// Refuses a configuration this host's part cannot run with.
    pub fn check_config(&self, config: &Config) -> Result<(), RoleError> {
        let transport = &config.transport;
        match (self.role, transport.backend) {
            (_, TransportBackend::Mem) => {
                return Err(RoleError(
                    "transport.backend = \"mem\" works inside one process only: `launch` needs shm or zenoh (or use `pickfleet train`)".into(),
                ));
            }
            (Role::Actors | Role::Learner, TransportBackend::Shm) => {
                return Err(RoleError(format!(
                    "{} needs transport.backend = \"zenoh\" (--transport zenoh): shm (iceoryx2) does not cross machines",
                    self.role.flag()
                )));
            }
            _ => {}
        }
        if self.role == Role::Actors && transport.zenoh.connect.is_empty() {
            return Err(RoleError(
                "--role actors needs --connect ENDPOINT (the learner's host, e.g. tcp/10.0.0.1:7447) or transport.zenoh.connect".into(),
            ));
        }
        let ids = self.actor_ids(config);
        if self.runs_actors() && ids.end as usize > transport.max_actors {
            return Err(RoleError(format!(
                "--first-id {} with {} actors gives ids up to {}: above transport.max_actors = {} (the most one learner serves)",
                self.first_id,
                ids.len(),
                ids.end.saturating_sub(1),
                transport.max_actors
            )));
        }
        Ok(())
    }

    /// For a whole zenoh fleet on this machine (`--role all`) with no endpoint configured and
    /// multicast scouting off, whose processes would never find each other: a free loopback
    /// endpoint (`tcp/127.0.0.1:PORT`) for the learner to listen on and everyone to connect to.
    /// None when any endpoint is configured, with scouting or TLS (its certificates name the
    /// hosts dialled: the endpoints are the user's), for another role or backend.
    pub fn loopback_endpoint(&self, config: &Config) -> std::io::Result<Option<String>> {
        let z = &config.transport.zenoh;
        if self.role != Role::All
            || config.transport.backend != TransportBackend::Zenoh
            || !z.listen.is_empty()
            || !z.connect.is_empty()
            || z.multicast_scouting
            || z.tls.enabled()
        {
            return Ok(None);
        }
        let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
        Ok(Some(format!("tcp/127.0.0.1:{port}")))
    }

    /// The `--set` overrides that make the fleet meet on `endpoint` (the learner listens there,
    /// everyone connects there).
    pub fn meet_on(endpoint: &str) -> Vec<String> {
        ["listen", "connect"]
            .iter()
            .map(|key| format!("transport.zenoh.{key}=[{endpoint:?}]"))
            .collect()
    }

    /// Whether this host runs the learner (and its checkpoints).
    pub fn runs_learner(&self) -> bool {
        self.role != Role::Actors
    }

    /// Whether this host runs actors.
    pub fn runs_actors(&self) -> bool {
        self.role != Role::Learner
    }

    /// The ids of this host's actors (empty when it runs none).
    pub fn actor_ids(&self, config: &Config) -> Range<u32> {
        if !self.runs_actors() {
            return 0..0;
        }
        let count = u32::try_from(config.fleet.actors).unwrap_or(u32::MAX);
        self.first_id..self.first_id.saturating_add(count)
    }

    /// The ids of this host's evaluators: they run with the whole fleet only.
    pub fn evaluator_ids(&self, config: &Config) -> Range<u32> {
        match self.role {
            Role::All => 0..config.fleet.evaluators as u32,
            Role::Learner | Role::Actors => 0..0,
        }
    }

    /// The children this host supervises; `shared` are the `--config`/`--set` arguments every
    /// child gets.
    pub fn children(&self, config: &Config, shared: &[OsString], resume: bool) -> Vec<ChildSpec> {
        let with_shared = |mut args: Vec<OsString>| {
            args.extend(shared.iter().cloned());
            args
        };
        let mut specs = Vec::new();
        if self.runs_learner() {
            let learner = |resume: bool| {
                let flag: &[&str] = if resume { &["learner", "--resume"] } else { &["learner"] };
                with_shared(flag.iter().map(OsString::from).collect())
            };
            specs.push(ChildSpec {
                name: "learner".into(),
                args: learner(resume),
                restart_args: learner(true),
                ends_fleet: true,
                stop_first: false,
            });
        }
        let numbered = |process: &str, id: u32, stop_first: bool| {
            let args = with_shared(vec![process.into(), "--id".into(), id.to_string().into()]);
            ChildSpec {
                name: format!("{process}-{id}"),
                args: args.clone(),
                restart_args: args,
                ends_fleet: false,
                stop_first,
            }
        };
        specs.extend(self.actor_ids(config).map(|id| numbered("actor", id, true)));
        specs.extend(self.evaluator_ids(config).map(|id| numbered("evaluator", id, false)));
        specs
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn zenoh_config(overrides: &[String]) -> Config {
        let mut all = vec!["transport.backend=\"zenoh\"".to_string()];
        all.extend_from_slice(overrides);
        pickfleet_config::load(None, &all).expect("config")
    }

    #[test]
    fn each_refused_combination_names_its_flag() {
        let refused = |flags: RoleFlags, flag: &str| {
            let e = HostPlan::from_flags(&flags).expect_err("refused").to_string();
            assert!(e.starts_with(flag), "{e}");
        };
        let connect = vec!["tcp/10.0.0.1:7447".to_string()];
        refused(
            RoleFlags { role: Role::Learner, connect: connect.clone(), ..Default::default() },
            "--connect",
        );
        refused(RoleFlags { role: Role::All, connect, ..Default::default() }, "--connect");
        refused(
            RoleFlags { role: Role::Learner, actors: Some(2), ..Default::default() },
            "--actors",
        );
        refused(RoleFlags { first_id: Some(2), ..Default::default() }, "--first-id");
        refused(RoleFlags { role: Role::Actors, resume: true, ..Default::default() }, "--resume");

        let shm = pickfleet_config::load(None, &[]).expect("defaults: shm");
        let actors = HostPlan { role: Role::Actors, first_id: 0 };
        assert!(actors.check_config(&shm).unwrap_err().to_string().starts_with("--role actors"));
        let no_connect = actors.check_config(&zenoh_config(&[])).unwrap_err().to_string();
        assert!(no_connect.contains("--connect"), "{no_connect}");
        let too_high = HostPlan { role: Role::Actors, first_id: 15 };
        let config = zenoh_config(&HostPlan::overrides(&RoleFlags {
            actors: Some(2),
            connect: vec!["tcp/10.0.0.1:7447".into()],
            ..Default::default()
        }));
        assert_eq!(config.transport.zenoh.connect, ["tcp/10.0.0.1:7447"]);
        assert!(too_high.check_config(&config).unwrap_err().to_string().starts_with("--first-id"));
    }

    #[test]
    fn a_whole_zenoh_fleet_without_endpoints_meets_on_a_loopback_port_and_no_other_does() {
        let all = HostPlan::default();
        let endpoint = all.loopback_endpoint(&zenoh_config(&[])).expect("a port").expect("chosen");
        assert!(endpoint.starts_with("tcp/127.0.0.1:"), "{endpoint}");
        let met = zenoh_config(&HostPlan::meet_on(&endpoint));
        assert_eq!(met.transport.zenoh.listen, std::slice::from_ref(&endpoint));
        assert_eq!(met.transport.zenoh.connect, [endpoint]);
        let untouched = |config: &Config, plan: HostPlan| {
            assert_eq!(plan.loopback_endpoint(config).expect("no error"), None);
        };
        untouched(&met, all);
        untouched(&zenoh_config(&["transport.zenoh.connect=['tcp/10.0.0.1:7447']".into()]), all);
        untouched(&zenoh_config(&["transport.zenoh.multicast_scouting=true".into()]), all);
        untouched(&pickfleet_config::load(None, &[]).expect("defaults: shm"), all);
        untouched(&zenoh_config(&[]), HostPlan { role: Role::Learner, first_id: 0 });
    }

    #[test]
    fn an_actor_host_runs_its_numbered_actors_and_nothing_else() {
        let flags = RoleFlags {
            role: Role::Actors,
            actors: Some(2),
            first_id: Some(2),
            connect: vec!["tcp/10.0.0.1:7447".into()],
            resume: false,
        };
        let plan = HostPlan::from_flags(&flags).expect("plan");
        let config = zenoh_config(&HostPlan::overrides(&flags));
        plan.check_config(&config).expect("valid");
        let names: Vec<String> =
            plan.children(&config, &[], false).into_iter().map(|c| c.name).collect();
        assert_eq!(names, ["actor-2", "actor-3"]);
        let learner = HostPlan { role: Role::Learner, first_id: 0 };
        let specs = learner.children(&config, &[], false);
        assert_eq!(specs.len(), 1);
        assert!(specs[0].ends_fleet && specs[0].restart_args.contains(&"--resume".into()));
    }
}
