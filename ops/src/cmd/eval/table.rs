//! The rows of `pickfleet eval` (and of the pipeline's evaluation table) as a Markdown table a
//! person reads: per cell the set, the mode, the episodes, completion, avg picked and success
//! rate with their 95 % intervals, and the episodes ended by a collision or an IK failure;
//! `–` where a value is undefined (no completed episode: no success rate).

use serde_json::Value;

/// `x` with `digits` decimals, `–` when it is not a number.
fn number(x: &Value, digits: usize) -> String {
    x.as_f64().map_or("–".to_string(), |x| format!("{x:.digits$}"))
}

/// `x [lo, hi]` with `digits` decimals; the interval is left out when there is none.
fn with_interval(x: &Value, interval: &Value, digits: usize) -> String {
    match interval.as_array().map(Vec::as_slice) {
        Some([lo, hi]) if x.is_number() => {
            format!("{} [{}, {}]", number(x, digits), number(lo, digits), number(hi, digits))
        }
        _ => number(x, digits),
    }
}

/// A JSON value as a cell: strings bare, numbers as they are, `–` for null or absent.
fn plain(x: &Value) -> String {
    match x {
        Value::Null => "–".to_string(),
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// The rows of `pickfleet eval` as a Markdown table; a checkpoint's rows (those with a
/// `version`) add its weights version and env steps.
pub fn markdown_table(rows: &[Value]) -> String {
    let checkpoint = rows.iter().any(|r| r.get("version").is_some());
    let mut header = vec![
        "cell",
        "set",
        "mode",
        "episodes",
        "completion [95 %]",
        "avg picked [95 %]",
        "success rate [95 %]",
        "collisions",
        "IK failures",
    ];
    if checkpoint {
        header.extend(["version", "env steps"]);
    }
    let mut text = format!("| {} |\n|{}", header.join(" | "), "---|".repeat(header.len()));
    for r in rows {
        let intervals = &r["intervals"];
        let mode = match r["greedy"].as_bool() {
            Some(true) => "greedy",
            Some(false) => "sampled",
            None => "–",
        };
        let mut cells = vec![
            format!("{}-{}", plain(&r["split"]), plain(&r["objects"])),
            plain(&r["set"]),
            mode.to_string(),
            plain(&r["episodes"]),
            with_interval(&r["completion"], &intervals["completion"], 3),
            with_interval(&r["avg_picked"], &intervals["avg_picked"], 2),
            with_interval(&r["success_rate"], &intervals["success_rate"], 3),
            plain(&r["collisions"]),
            plain(&r["ik_failures"]),
        ];
        if checkpoint {
            cells.extend([plain(&r["version"]), plain(&r["env_steps"])]);
        }
        text.push_str(&format!("\n| {} |", cells.join(" | ")));
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_row_reads_with_intervals_and_no_debug_forms() {
        let rows = [serde_json::json!({
            "split": "test", "objects": 20, "episodes": 200, "set": "test", "greedy": true,
            "completion": 0.84, "avg_picked": 19.6, "success_rate": 0.8827,
            "collisions": 7, "ik_failures": 1, "version": 2334, "env_steps": 180007,
            "intervals": {
                "completion": [0.78, 0.885], "avg_picked": [19.4, 19.8],
                "success_rate": [0.87, 0.89],
            },
        })];
        let table = markdown_table(&rows);
        assert_eq!(table.lines().count(), 3, "{table}");
        assert!(
            table.ends_with(
                "| test-20 | test | greedy | 200 | 0.840 [0.780, 0.885] | 19.60 [19.40, 19.80] \
                 | 0.883 [0.870, 0.890] | 7 | 1 | 2334 | 180007 |"
            ),
            "{table}"
        );
    }

    #[test]
    fn an_undefined_success_rate_is_a_dash_and_a_heuristic_has_no_version() {
        let rows = [serde_json::json!({
            "split": "novel", "objects": 3, "episodes": 2, "set": "validation",
            "completion": 0.0, "avg_picked": 1.5, "success_rate": null, "collisions": 2,
            "ik_failures": 0,
            "intervals": { "completion": [0.0, 0.66], "avg_picked": [1.0, 2.0], "success_rate": null },
        })];
        let table = markdown_table(&rows);
        assert!(!table.contains("version") && !table.contains("Some("), "{table}");
        assert!(
            table.ends_with(
                "| novel-3 | validation | – | 2 | 0.000 [0.000, 0.660] | 1.50 [1.00, 2.00] | – | 2 | 0 |"
            ),
            "{table}"
        );
    }
}
