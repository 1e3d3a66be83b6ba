//! Where the actors' steps go, for the status line: the shares of the batched inference, the
//! simulator's physics (the drop, the re-settle), the planner's labels, the rest of the
//! environments' work (rendering, the grasp, the arm's check of the chosen cell, recording) and
//! the transport, between two reads of the actors' time counters (`pickfleet_actor_*_seconds_total`).
//! With several `actor.env_threads` the environments' seconds are summed over threads, so the
//! shares are of the work, not of the wall clock.

use pickfleet_metrics::scrape::metric_value;

/// Seconds the actors spent, summed over actors (counters read at one moment).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ActorSeconds {
    pub inference: f64,
    /// The environments' steps and episode starts, physics and labels included.
    pub env: f64,
    pub physics: f64,
    pub labels: f64,
    pub transport: f64,
}

impl ActorSeconds {
    /// Adds one actor's counters from its metrics text.
    pub fn add_actor(&mut self, text: &str) {
        let value = |name: &str| metric_value(text, name).unwrap_or(0.0);
        self.inference += value("pickfleet_actor_inference_seconds_total");
        self.env += value("pickfleet_actor_env_seconds_total");
        self.physics += value("pickfleet_actor_physics_seconds_total");
        self.labels += value("pickfleet_actor_labels_seconds_total");
        self.transport += value("pickfleet_actor_transport_seconds_total");
    }

    /// The shares of the time spent between `earlier` and `self`; `None` when no time passed or
    /// a counter went back (an actor restarted).
    pub fn shares_since(&self, earlier: &Self) -> Option<StepShares> {
        let d = |now: f64, then: f64| now - then;
        let inference = d(self.inference, earlier.inference);
        let env = d(self.env, earlier.env);
        let physics = d(self.physics, earlier.physics);
        let labels = d(self.labels, earlier.labels);
        let transport = d(self.transport, earlier.transport);
        let other_env = env - physics - labels;
        let parts = [inference, physics, labels, transport];
        if parts.iter().any(|&p| p < 0.0) || other_env < -1e-9 {
            return None;
        }
        let total = inference + env + transport;
        (total > 0.0).then(|| StepShares {
            inference: inference / total,
            physics: physics / total,
            labels: labels / total,
            other_env: other_env.max(0.0) / total,
            transport: transport / total,
        })
    }
}

/// Shares (0–1) of the actors' step time.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepShares {
    pub inference: f64,
    pub physics: f64,
    pub labels: f64,
    /// The environments' work besides physics and labels.
    pub other_env: f64,
    pub transport: f64,
}

impl StepShares {
    pub fn json(&self) -> serde_json::Value {
        serde_json::json!({
            "inference": self.inference, "physics": self.physics, "labels": self.labels,
            "other_env": self.other_env, "transport": self.transport,
        })
    }
}

impl std::fmt::Display for StepShares {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let pct = |v: f64| (100.0 * v).round();
        write!(
            f,
            "actor step: inference {}%, physics {}%, labels {}%, other env {}%, transport {}%",
            pct(self.inference),
            pct(self.physics),
            pct(self.labels),
            pct(self.other_env),
            pct(self.transport)
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shares_split_the_time_between_two_reads() {
        let mut then = ActorSeconds::default();
        then.add_actor("pickfleet_actor_env_seconds_total 1\n");
        let mut now = ActorSeconds::default();
        now.add_actor(
            "pickfleet_actor_inference_seconds_total 2\npickfleet_actor_env_seconds_total 7\n\
             pickfleet_actor_physics_seconds_total 1\npickfleet_actor_labels_seconds_total 3\n\
             pickfleet_actor_transport_seconds_total 2\n",
        );
        let shares = now.shares_since(&then).expect("time passed");
        assert_eq!(
            shares,
            StepShares {
                inference: 0.2,
                physics: 0.1,
                labels: 0.3,
                other_env: 0.2,
                transport: 0.2
            }
        );
        assert_eq!(
            shares.to_string(),
            "actor step: inference 20%, physics 10%, labels 30%, other env 20%, transport 20%"
        );
        // An actor that restarted reads less than before: no shares rather than wrong ones.
        assert_eq!(then.shares_since(&now), None);
        assert_eq!(then.shares_since(&then), None);
    }
}
