//! The summary statistic the benchmark subcommands report.

/// The median of `values` (the upper one of an even count; 0 when there are none). Sorts them.
pub fn median(values: &mut [f64]) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}
