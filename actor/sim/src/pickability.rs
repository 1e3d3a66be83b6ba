//! Pickability: whether an object instance can be picked by the suction cup when it
//! lies alone in the basket. Each instance is dropped alone with a run of seeds; a drop is
//! pickable when some cell that shows a surface would pick it (the oracle's test:
//! [`Env::predict`] holds it with a clear approach). Every procedural instance must pass in at
//! least 99 of 100 drops; an imported set is measured, not filtered.

use crate::config::SimConfig;
use crate::env::{Env, Pixel};
use crate::objects::ObjectModel;
use crate::oracle::{ranked_cells, rays_hold};
use crate::{SimError, Split};
use serde::Serialize;
use std::ops::Range;
use std::sync::Arc;

/// The cells of one view that pick.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct Census {
    /// Cells that show a surface (valid cells).
    pub surface_cells: usize,
    /// Of those checked, cells that would pick an object without ending the episode.
    pub picking_cells: usize,
    /// Cells checked (all surface cells, or up to the first picking one).
    pub checked: usize,
    /// The best-ranked picking cell.
    pub first_picking_cell: Option<Pixel>,
}

/// Checks the surface cells of `env`'s current view in the oracle's order; with `all` false it
/// stops at the first picking cell.
pub fn census(env: &Env, all: bool) -> Census {
    let cells = ranked_cells(env.observation(), env);
    let mut out = Census { surface_cells: cells.len(), ..Census::default() };
    for cell in cells {
        out.checked += 1;
        if !rays_hold(env, cell) {
            continue;
        }
        if env.predict(cell).is_ok_and(|p| p.held().is_some()) {
            out.picking_cells += 1;
            out.first_picking_cell.get_or_insert(cell);
            if !all {
                break;
            }
        }
    }
    out
}

/// One instance dropped alone with a run of seeds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InstancePickability {
    /// Instance name.
    pub name: String,
    /// Its family.
    pub family: String,
    /// Drops made.
    pub drops: usize,
    /// Drops with at least one picking cell.
    pub pickable_drops: usize,
    /// Drops in which the object left the basket (counted as not pickable).
    pub lost_drops: usize,
    /// Mean over the drops of picking cells / surface cells (only with a full census).
    pub mean_picking_share: Option<f64>,
}

/// Drops `model` alone once per seed of `seeds` and checks its cells (all of them with `all`,
/// else up to the first picking cell).
pub fn instance_pickability(
    env: &mut Env,
    model: &Arc<ObjectModel>,
    seeds: Range<u64>,
    all: bool,
) -> InstancePickability {
    let mut out = InstancePickability {
        name: model.name.clone(),
        family: model.family.clone(),
        drops: 0,
        pickable_drops: 0,
        lost_drops: 0,
        mean_picking_share: None,
    };
    let mut share_sum = 0.0;
    for seed in seeds {
        out.drops += 1;
        env.reset_with_models(seed, std::slice::from_ref(model));
        if env.scene().objects.is_empty() {
            out.lost_drops += 1;
            continue;
        }
        let c = census(env, all);
        out.pickable_drops += usize::from(c.picking_cells > 0);
        share_sum += c.picking_cells as f64 / c.surface_cells.max(1) as f64;
    }
    if all && out.drops > 0 {
        out.mean_picking_share = Some(share_sum / out.drops as f64);
    }
    out
}

/// Every instance of `split` (as `config` builds it), each dropped alone with `seeds`.
pub fn split_pickability(
    config: &SimConfig,
    split: Split,
    seeds: Range<u64>,
    all: bool,
) -> Result<Vec<InstancePickability>, SimError> {
    let mut env = Env::new(config, split)?;
    let models = env.object_models().to_vec();
    Ok(models.iter().map(|m| instance_pickability(&mut env, m, seeds.clone(), all)).collect())
}

/// Instances of one family, aggregated.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FamilyPickability {
    /// Family name.
    pub family: String,
    /// Instances measured.
    pub instances: usize,
    /// Share of all drops with a picking cell.
    pub pickable: f64,
    /// Mean share of surface cells that pick (full census only).
    pub mean_picking_share: Option<f64>,
    /// The instance with the fewest pickable drops, and its share.
    pub worst: (String, f64),
}

/// Per-family aggregates of instance results, in order of first appearance.
pub fn by_family(instances: &[InstancePickability]) -> Vec<FamilyPickability> {
    let mut families: Vec<String> = Vec::new();
    for i in instances {
        if !families.contains(&i.family) {
            families.push(i.family.clone());
        }
    }
    families
        .into_iter()
        .map(|family| {
            let members: Vec<&InstancePickability> =
                instances.iter().filter(|i| i.family == family).collect();
            let drops: usize = members.iter().map(|i| i.drops).sum();
            let pickable: usize = members.iter().map(|i| i.pickable_drops).sum();
            let shares: Vec<f64> = members.iter().filter_map(|i| i.mean_picking_share).collect();
            let share = |i: &InstancePickability| i.pickable_drops as f64 / i.drops.max(1) as f64;
            let worst = members
                .iter()
                .min_by(|a, b| share(a).total_cmp(&share(b)))
                .map_or((String::new(), 0.0), |i| (i.name.clone(), share(i)));
            FamilyPickability {
                family,
                instances: members.len(),
                pickable: pickable as f64 / drops.max(1) as f64,
                mean_picking_share: (shares.len() == members.len() && !shares.is_empty())
                    .then(|| shares.iter().sum::<f64>() / shares.len() as f64),
                worst,
            }
        })
        .collect()
}
