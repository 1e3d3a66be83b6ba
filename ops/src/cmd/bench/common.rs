//! What the benches share: the backend choice, the one clock reader ([`clock_ns`]) and the
//! clocks built on it, percentiles, a free loopback endpoint, the load average.

use clap::ValueEnum;
use pickfleet_config::TransportBackend;

#[derive(Debug, Clone, Copy, ValueEnum)]
pub(super) enum Backend {
    Shm,
    Zenoh,
    Mem,
}

impl Backend {
    pub(super) fn name(self) -> &'static str {
        match self {
            Backend::Shm => "shm",
            Backend::Zenoh => "zenoh",
            Backend::Mem => "mem",
        }
    }

    pub(super) fn backend(self) -> TransportBackend {
        match self {
            Backend::Shm => TransportBackend::Shm,
            Backend::Zenoh => TransportBackend::Zenoh,
            Backend::Mem => TransportBackend::Mem,
        }
    }
}

pub(super) fn percentile(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() as f64 - 1.0) * p).round() as usize]
}

/// Nanoseconds of `clock` (`clock_gettime`); `None` where the system refuses it.
pub(super) fn clock_ns(clock: libc::clockid_t) -> Option<u64> {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec into the valid, exclusively borrowed one given.
    let rc = unsafe { libc::clock_gettime(clock, &mut ts) };
    (rc == 0)
        .then(|| (ts.tv_sec as u64).saturating_mul(1_000_000_000).saturating_add(ts.tv_nsec as u64))
}

/// A zenoh endpoint on a free loopback port, for a bench's own fleet (zenoh's scouting is off,
/// so its processes find each other only through endpoints).
pub(super) fn free_loopback_endpoint() -> std::io::Result<String> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    Ok(format!("tcp/127.0.0.1:{port}"))
}

/// The 1, 5 and 15 minute load averages (Linux), as context for the numbers.
pub(super) fn load_average() -> Option<String> {
    let text = std::fs::read_to_string("/proc/loadavg").ok()?;
    Some(text.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
}

/// Nanoseconds of `CLOCK_MONOTONIC` (0 where the system refuses it): the same clock in every
/// process of this machine.
pub(super) fn monotonic_ns() -> u64 {
    clock_ns(libc::CLOCK_MONOTONIC).unwrap_or(0)
}

/// CPU time this thread has used, in seconds (NaN where the system refuses it). With one torch
/// thread all of torch's work runs on the calling thread, so on a busy machine this is a
/// bench's own cost, free of the time other processes hold the core.
pub(super) fn thread_cpu_secs() -> f64 {
    clock_ns(libc::CLOCK_THREAD_CPUTIME_ID).map_or(f64::NAN, |ns| ns as f64 * 1e-9)
}
