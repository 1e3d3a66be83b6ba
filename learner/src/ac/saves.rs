//! [`Saves`]: the learner loop's checkpoint writes. A save that fails (a full disk, a quota, a
//! volume gone read-only) does not stop training: the store removed what it wrote, so the
//! newest whole checkpoint stays what it was; the failure is logged once per kind
//! ([`CheckpointError::kind`]) and every one is counted in
//! `pickfleet_learner_checkpoint_failures_total{kind}`. Stopping instead would only hand the
//! supervisor a learner that restarts into the same full disk.

use pickfleet_metrics::CellLabels;
use pickfleet_nets::checkpoint::{Checkpoint, CheckpointError, CheckpointStore};
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use std::collections::BTreeSet;
use std::path::PathBuf;

/// Where the counts go (the learner process's registered families).
#[derive(Debug, Clone)]
pub struct SaveMetrics {
    /// `pickfleet_learner_checkpoints_total`.
    pub written: Counter,
    /// `pickfleet_learner_checkpoint_failures_total{kind}`.
    pub failed: Family<CellLabels, Counter>,
}

impl SaveMetrics {
    fn failed(&self, kind: &str) -> Counter {
        self.failed.get_or_create(&vec![("kind".to_string(), kind.to_string())]).clone()
    }
}

/// The store and what its failures were.
#[derive(Debug)]
pub(crate) struct Saves {
    pub store: CheckpointStore,
    logged: BTreeSet<&'static str>,
    failed_in_a_row: u64,
    metrics: Option<SaveMetrics>,
}

impl Saves {
    pub fn new(store: CheckpointStore) -> Self {
        Self { store, logged: BTreeSet::new(), failed_in_a_row: 0, metrics: None }
    }

    /// Counts into `metrics` from now on; every kind is exported at 0 from the start, so an
    /// alert sees the first failure as an increase.
    pub fn set_metrics(&mut self, metrics: SaveMetrics) {
        for kind in CheckpointError::KINDS {
            metrics.failed(kind);
        }
        self.metrics = Some(metrics);
    }

    /// Saves `checkpoint`; returns its directory, or None when the save failed (logged and
    /// counted here).
    pub fn save(&mut self, checkpoint: &Checkpoint) -> Option<PathBuf> {
        match self.store.save(checkpoint) {
            Ok(path) => {
                if let Some(m) = &self.metrics {
                    m.written.inc();
                }
                if self.failed_in_a_row > 0 {
                    tracing::info!(
                        "checkpoint {} written, after {} failed saves",
                        path.display(),
                        self.failed_in_a_row
                    );
                }
                self.failed_in_a_row = 0;
                Some(path)
            }
            Err(e) => {
                self.failed(&e, checkpoint.state.version);
                None
            }
        }
    }

    fn failed(&mut self, e: &CheckpointError, version: u64) {
        let kind = e.kind();
        self.failed_in_a_row += 1;
        if let Some(m) = &self.metrics {
            m.failed(kind).inc();
        }
        let mut reason = e.to_string();
        let mut source = std::error::Error::source(e);
        while let Some(s) = source {
            reason.push_str(&format!(": {s}"));
            source = s.source();
        }
        if !self.logged.insert(kind) {
            tracing::debug!("checkpoint at version {version} not written ({kind}): {reason}");
            return;
        }
        let newest = match self.store.list().ok().and_then(|l| l.last().cloned()) {
            Some(path) => format!("the newest whole checkpoint is still {}", path.display()),
            None => "there is no whole checkpoint yet".to_string(),
        };
        tracing::error!(
            "checkpoint at version {version} not written ({kind}): {reason}; training goes on \
             and {newest}; further `{kind}` failures are only counted \
             (pickfleet_learner_checkpoint_failures_total)"
        );
    }
}
