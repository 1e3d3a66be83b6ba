//! What every pickfleet process exports about itself, read from `/proc/self` at each scrape:
//! `process_resident_memory_bytes`, `process_open_fds` and `process_threads` (the names of the
//! Prometheus client libraries' process collectors, so the usual alerts and dashboards apply).
//! Off Linux, or if `/proc` cannot be read, the samples are left out.

use prometheus_client::collector::Collector;
use prometheus_client::encoding::{DescriptorEncoder, EncodeMetric};
use prometheus_client::metrics::gauge::ConstGauge;
use prometheus_client::registry::Registry;

/// The collector; [`register`] adds it to a registry.
#[derive(Debug, Default)]
pub struct ProcessCollector;

/// Adds the process samples to `registry`.
pub fn register(registry: &mut Registry) {
    registry.register_collector(Box::new(ProcessCollector));
}

/// Resident memory in bytes and threads, from `/proc/self/status`.
fn status() -> Option<(i64, i64)> {
    let text = std::fs::read_to_string("/proc/self/status").ok()?;
    let field = |name: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|rest| rest.split_whitespace().next())
            .and_then(|v| v.parse::<i64>().ok())
    };
    Some((field("VmRSS:")? * 1024, field("Threads:")?))
}

fn open_fds() -> Option<i64> {
    Some(std::fs::read_dir("/proc/self/fd").ok()?.count() as i64)
}

impl Collector for ProcessCollector {
    fn encode(&self, mut encoder: DescriptorEncoder) -> Result<(), std::fmt::Error> {
        let (rss, threads) = status().unzip();
        let samples = [
            ("process_resident_memory_bytes", "Resident memory of the process in bytes", rss),
            ("process_open_fds", "Open file descriptors of the process", open_fds()),
            ("process_threads", "Threads of the process", threads),
        ];
        for (name, help, value) in samples {
            if let Some(value) = value {
                let gauge = ConstGauge::new(value);
                let metric = encoder.encode_descriptor(name, help, None, gauge.metric_type())?;
                gauge.encode(metric)?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_registry_with_the_collector_shows_this_process() {
        let mut registry = prometheus_client::registry::Registry::default();
        super::register(&mut registry);
        let text = crate::render(&registry);
        let rss = crate::scrape::metric_value(&text, "process_resident_memory_bytes")
            .expect("resident memory exported");
        assert!(rss > 1e6, "{rss} bytes resident?\n{text}");
        let threads = crate::scrape::metric_value(&text, "process_threads").expect("threads");
        assert!(threads >= 1.0);
        assert!(crate::scrape::metric_value(&text, "process_open_fds").expect("fds") >= 3.0);
    }
}
