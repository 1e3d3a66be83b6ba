//! The evaluation sets (`eval.set`): which bins an evaluation plays — the episode seeds and the
//! object instances. One switch for `pickfleet eval`, `pickfleet train`'s periodic evaluation,
//! the fleet's evaluator and the pipeline's table:
//!
//! - `validation`: its own seeds and its own object instances (the procedural families drawn
//!   from [`VALIDATION_FAMILY_SEED`] instead of `sim.objects.family_seed`), what every decision is
//!   read on;
//! - `test`: the reserved test seeds on the instances of `sim.objects.family_seed` (the ones
//!   training's train split comes from), read once per candidate that ships;
//! - `legacy`: seeds from 0 on those instances: the bins of every table before the sets existed
//!   (seeds 0–49), kept for comparison with them and with the paper.
//!
//! Each set owns a block of [`SEEDS_PER_SET`] seeds (legacy from 0, validation from 10⁹, test
//! from 2·10⁹); episode `i` plays the block's first seed + `eval.seed` + `i`, and
//! [`EvalSet::first_seed`] refuses an offset and episode count that would leave the block, so
//! the sets' seeds never overlap.

use crate::{Config, InvalidValue, SimConfig};
use serde::{Deserialize, Serialize};

/// Seeds each set owns.
pub const SEEDS_PER_SET: u64 = 1_000_000_000;

/// `sim.objects.family_seed` of the validation set's instances. Procedural instance `i` of a
/// split is drawn from `splitmix(family_seed ^ stream)` (stream 1, 2, 3 for train, test, novel),
/// so two family seeds share an instance stream exactly when they differ in the lowest two bits
/// only: this one shares none with the default 2024 (2024–2027 would).
pub const VALIDATION_FAMILY_SEED: u64 = 4242;

/// Which bins an evaluation plays (`eval.set`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EvalSet {
    /// Own seeds, own object instances: every decision is read here.
    Validation,
    /// The reserved test seeds on the shipped instances: the table of a candidate that ships.
    Test,
    /// Seeds from 0 on the shipped instances: the tables before the sets existed.
    Legacy,
}

impl EvalSet {
    /// Every set, in the order of their seed blocks' use in the docs.
    pub const ALL: [EvalSet; 3] = [EvalSet::Validation, EvalSet::Test, EvalSet::Legacy];

    /// The set's name as `eval.set` spells it.
    pub fn name(self) -> &'static str {
        match self {
            EvalSet::Validation => "validation",
            EvalSet::Test => "test",
            EvalSet::Legacy => "legacy",
        }
    }

    /// The first seed of the set's block.
    pub fn block_start(self) -> u64 {
        match self {
            EvalSet::Legacy => 0,
            EvalSet::Validation => SEEDS_PER_SET,
            EvalSet::Test => 2 * SEEDS_PER_SET,
        }
    }

    /// The seed of episode 0 of `episodes` episodes offset by `offset` (`eval.seed`) into the
    /// block; refused when the last episode would leave the block.
    pub fn first_seed(self, offset: u64, episodes: usize) -> Result<u64, InvalidValue> {
        if offset.saturating_add(episodes as u64) > SEEDS_PER_SET {
            return Err(InvalidValue::new(
                "seed",
                format!(
                    "{offset} + {episodes} episodes leaves the {} set's {SEEDS_PER_SET} seeds \
                     (each set owns its own block of seeds)",
                    self.name()
                ),
            ));
        }
        Ok(self.block_start() + offset)
    }

    /// The object family seed of the set: [`VALIDATION_FAMILY_SEED`] for validation, `shipped`
    /// (`sim.objects.family_seed`) otherwise.
    pub fn family_seed(self, shipped: u64) -> u64 {
        match self {
            EvalSet::Validation => VALIDATION_FAMILY_SEED,
            EvalSet::Test | EvalSet::Legacy => shipped,
        }
    }
}

impl std::fmt::Display for EvalSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The bins of one evaluation: the set, the simulator config it plays (the object instances of
/// the set) and the seed of its first episode.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalBins {
    /// The set (`eval.set`).
    pub set: EvalSet,
    /// `config.sim` with the set's `objects.family_seed`.
    pub sim: SimConfig,
    /// Episode `i` plays seed `first_seed + i`.
    pub first_seed: u64,
}

impl EvalBins {
    /// What the report of an evaluation says about its bins (`set`, `first_seed`,
    /// `family_seed`; `family_seed` is `None` for an imported object set, which the seed does
    /// not change).
    pub fn family_seed(&self) -> Option<u64> {
        self.sim.objects.dir.as_os_str().is_empty().then_some(self.sim.objects.family_seed)
    }
}

impl Config {
    /// The bins `episodes` episodes of `eval.set` play (`eval.seed` offsets them in the set's
    /// seed block). The error names `eval.seed`.
    pub fn eval_bins(&self, episodes: usize) -> Result<EvalBins, InvalidValue> {
        let set = self.eval.set;
        let first_seed = set
            .first_seed(self.eval.seed, episodes)
            .map_err(|e| InvalidValue::new(format!("eval.{}", e.key), e.reason))?;
        let mut sim = self.sim.clone();
        sim.objects.family_seed = set.family_seed(self.sim.objects.family_seed);
        Ok(EvalBins { set, sim, first_seed })
    }

    /// Refuses a `sim.objects.family_seed` that shares an instance stream with the validation
    /// set's (training would meet validation instances).
    pub(crate) fn validate_family_seed(&self) -> Result<(), InvalidValue> {
        if self.sim.objects.family_seed ^ VALIDATION_FAMILY_SEED < 4 {
            return Err(InvalidValue::new(
                "sim.objects.family_seed",
                format!(
                    "must not be {}–{}: those instances are the validation set's (eval.set = \
                     \"validation\")",
                    VALIDATION_FAMILY_SEED & !3,
                    VALIDATION_FAMILY_SEED | 3
                ),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with(set: EvalSet) -> Config {
        let mut c = Config::default();
        c.eval.set = set;
        c
    }

    #[test]
    fn the_sets_play_other_seeds_and_validation_other_instances() {
        let bins: Vec<EvalBins> =
            EvalSet::ALL.iter().map(|&s| with(s).eval_bins(200).unwrap()).collect();
        let (validation, test, legacy) = (&bins[0], &bins[1], &bins[2]);
        assert_eq!(validation.set, EvalSet::Validation);
        assert_eq!(legacy.first_seed, 0, "the legacy set keeps seeds 0–49");
        assert_eq!(test.first_seed, 2 * SEEDS_PER_SET);
        assert_eq!(validation.first_seed, SEEDS_PER_SET);
        let shipped = Config::default().sim.objects.family_seed;
        assert_eq!(
            (test.sim.objects.family_seed, legacy.sim.objects.family_seed),
            (shipped, shipped)
        );
        assert_eq!(validation.sim.objects.family_seed, VALIDATION_FAMILY_SEED);
        assert_ne!(VALIDATION_FAMILY_SEED ^ shipped, 0);
        assert!(VALIDATION_FAMILY_SEED ^ shipped >= 4, "no shared instance stream");
        // Everything else of the simulator is the config's own.
        let mut sim = validation.sim.clone();
        sim.objects.family_seed = shipped;
        assert_eq!(sim, Config::default().sim);
        assert_eq!(validation.family_seed(), Some(VALIDATION_FAMILY_SEED));
    }

    #[test]
    fn the_same_config_gives_the_same_bins() {
        for set in EvalSet::ALL {
            assert_eq!(with(set).eval_bins(50).unwrap(), with(set).eval_bins(50).unwrap());
        }
    }

    #[test]
    fn an_offset_moves_the_seeds_inside_its_block_only() {
        let mut c = with(EvalSet::Validation);
        c.eval.seed = 50;
        assert_eq!(c.eval_bins(50).unwrap().first_seed, SEEDS_PER_SET + 50);
        c.eval.seed = SEEDS_PER_SET - 10;
        assert_eq!(c.eval_bins(10).unwrap().first_seed, 2 * SEEDS_PER_SET - 10);
        let err = c.eval_bins(11).unwrap_err();
        assert_eq!(err.key, "eval.seed", "{err}");
        assert!(err.reason.contains("validation"), "{err}");
    }

    #[test]
    fn a_family_seed_sharing_the_validation_instances_is_refused() {
        for seed in [VALIDATION_FAMILY_SEED, VALIDATION_FAMILY_SEED ^ 3] {
            let mut c = Config::default();
            c.sim.objects.family_seed = seed;
            let err = c.validate().unwrap_err();
            assert_eq!(err.key, "sim.objects.family_seed", "{err}");
        }
        let mut c = Config::default();
        c.sim.objects.family_seed = VALIDATION_FAMILY_SEED ^ 4;
        c.validate().unwrap();
    }

    #[test]
    fn the_set_is_read_from_its_key_and_a_bad_one_is_refused() {
        let c = crate::load(None, &["eval.set=\"test\"".to_string()]).unwrap();
        assert_eq!(c.eval.set, EvalSet::Test);
        assert_eq!(Config::default().eval.set, EvalSet::Validation, "the default");
        let err = crate::load(None, &["eval.set=\"fresh\"".to_string()]).unwrap_err();
        assert!(err.to_string().contains("eval.set"), "{err}");
    }
}
