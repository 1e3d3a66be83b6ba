//! Seeded initialization. libtorch draws initial weights (and `randn`) from one process-wide
//! generator, so "same seed, same weights" holds only while a seeded build has that generator to
//! itself: another thread drawing between `manual_seed` and the last initializer shifts every
//! draw after it. [`seeded`] serializes the draws; every network this workspace builds is built
//! inside it (tests included, since the test harness runs them on parallel threads).

use std::sync::{Mutex, PoisonError};

/// Guards libtorch's default CPU generator (torch's own state; this lock only orders its users).
static TORCH_GENERATOR: Mutex<()> = Mutex::new(());

/// Runs `draw` with libtorch's generator seeded with `seed` and held by this thread alone.
/// `draw` must not call `seeded` itself (the lock is not reentrant).
pub fn seeded<T>(seed: u64, draw: impl FnOnce() -> T) -> T {
    let _held = TORCH_GENERATOR.lock().unwrap_or_else(PoisonError::into_inner);
    tch::manual_seed(seed as i64);
    draw()
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind, Tensor};

    #[test]
    fn the_same_seed_draws_the_same_values_while_other_threads_draw() {
        let draw = |seed| seeded(seed, || Tensor::randn([4096], (Kind::Float, Device::Cpu)));
        let reference = draw(7);
        let noise = std::thread::spawn(move || {
            for i in 0..200 {
                let _ = draw(i);
            }
        });
        for _ in 0..200 {
            assert!(draw(7).equal(&reference));
        }
        noise.join().unwrap();
        assert!(!draw(8).equal(&reference));
    }
}
