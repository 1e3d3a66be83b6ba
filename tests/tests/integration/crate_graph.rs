//! The workspace's dependency rules (docs/architecture.md, "Crates and their rules"), read from
//! `cargo metadata`: every edge between pickfleet crates must be one the table allows, torch
//! (`tch`, `torch-sys`) may not reach config, stats, dataset, transport, metrics or sim, rapier
//! (`rapier3d`, `parry3d`) may not reach config, stats, dataset, transport or the learner's side
//! (learner, cods), the backends' libraries (`iceoryx2`, `zenoh`) may not reach the transport core
//! or its conformance suite, and the learner's side reaches neither the simulator nor the actor —
//! directly or through another pickfleet crate. Every kind of dependency counts (normal, build,
//! dev). Other external crates are free. Every crate that links libtorch gets its rpath from the
//! build-support crate `pickfleet-torch-rpath`, a build dependency that `cargo metadata` shows.

use pickfleet_tests::repo_root;
use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

/// Which pickfleet crates each pickfleet crate may depend on.
const ALLOWED: &[(&str, &[&str])] = &[
    ("pickfleet-config", &[]),
    ("pickfleet-stats", &[]),
    ("pickfleet-dataset", &[]),
    ("pickfleet-torch-rpath", &[]),
    ("pickfleet-metrics", &["pickfleet-config"]),
    ("pickfleet-transport", &["pickfleet-config"]),
    ("pickfleet-transport-conformance", &["pickfleet-transport"]),
    ("pickfleet-transport-shm", &["pickfleet-config", "pickfleet-transport"]),
    ("pickfleet-transport-zenoh", &["pickfleet-config", "pickfleet-transport"]),
    (
        "pickfleet-transport-all",
        &[
            "pickfleet-config",
            "pickfleet-transport",
            "pickfleet-transport-shm",
            "pickfleet-transport-zenoh",
        ],
    ),
    ("pickfleet-nets", &["pickfleet-config", "pickfleet-torch-rpath"]),
    ("pickfleet-sim", &["pickfleet-config", "pickfleet-dataset", "pickfleet-stats"]),
    ("pickfleet-sim-python", &["pickfleet-config", "pickfleet-sim"]),
    (
        "pickfleet-actor",
        &[
            "pickfleet-config",
            "pickfleet-sim",
            "pickfleet-transport",
            "pickfleet-transport-all",
            "pickfleet-nets",
            "pickfleet-metrics",
            "pickfleet-torch-rpath",
        ],
    ),
    (
        "pickfleet-learner",
        &[
            "pickfleet-transport",
            "pickfleet-transport-all",
            "pickfleet-nets",
            "pickfleet-metrics",
            "pickfleet-config",
            "pickfleet-stats",
            "pickfleet-torch-rpath",
        ],
    ),
    (
        "pickfleet-cods",
        &[
            "pickfleet-config",
            "pickfleet-dataset",
            "pickfleet-stats",
            "pickfleet-nets",
            "pickfleet-torch-rpath",
        ],
    ),
    ("pickfleet", &["*"]),
    ("pickfleet-tests", &["*"]),
];

/// Torch may not reach these crates.
const TORCH_FREE: &[&str] = &[
    "pickfleet-config",
    "pickfleet-torch-rpath",
    "pickfleet-stats",
    "pickfleet-dataset",
    "pickfleet-transport",
    "pickfleet-transport-conformance",
    "pickfleet-transport-shm",
    "pickfleet-transport-zenoh",
    "pickfleet-transport-all",
    "pickfleet-metrics",
    "pickfleet-sim",
    "pickfleet-sim-python",
];

/// Rapier (and the simulator, the actor) may not reach these crates.
const PHYSICS_FREE: &[&str] = &[
    "pickfleet-config",
    "pickfleet-stats",
    "pickfleet-dataset",
    "pickfleet-transport",
    "pickfleet-transport-conformance",
    "pickfleet-transport-shm",
    "pickfleet-transport-zenoh",
    "pickfleet-transport-all",
    "pickfleet-learner",
    "pickfleet-cods",
];

/// The transport core and its conformance suite use no backend's library: each backend is a
/// crate of its own.
const BACKEND_FREE: &[&str] = &["pickfleet-transport", "pickfleet-transport-conformance"];

/// Crates that may not reach a pickfleet crate, and the crates they are kept from.
const KEPT_OUT: &[(&str, &[&str])] = &[
    ("iceoryx2", BACKEND_FREE),
    ("zenoh", BACKEND_FREE),
    ("tch", TORCH_FREE),
    ("torch-sys", TORCH_FREE),
    ("rapier3d", PHYSICS_FREE),
    ("parry3d", PHYSICS_FREE),
    ("pickfleet-sim", &["pickfleet-learner", "pickfleet-cods"]),
    ("pickfleet-actor", &["pickfleet-learner", "pickfleet-cods"]),
];

/// `cargo metadata --no-deps` of the workspace.
fn metadata() -> serde_json::Value {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args(["metadata", "--format-version", "1", "--no-deps", "--offline"])
        .current_dir(repo_root())
        .output()
        .expect("run cargo metadata");
    assert!(out.status.success(), "cargo metadata: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("metadata JSON")
}

/// Each workspace crate's declared dependencies (names), from `cargo metadata --no-deps`.
fn declared() -> BTreeMap<String, BTreeSet<String>> {
    metadata()["packages"]
        .as_array()
        .expect("packages")
        .iter()
        .map(|p| {
            let deps = p["dependencies"]
                .as_array()
                .expect("dependencies")
                .iter()
                .map(|d| d["name"].as_str().expect("name").to_string())
                .collect();
            (p["name"].as_str().expect("name").to_string(), deps)
        })
        .collect()
}

/// The edges `graph` has that [`ALLOWED`] does not, and the [`KEPT_OUT`] crates that reach a
/// crate they are kept from (with the path that brings them).
fn violations(graph: &BTreeMap<String, BTreeSet<String>>) -> Vec<String> {
    let allowed: BTreeMap<&str, &[&str]> = ALLOWED.iter().copied().collect();
    let mut found = Vec::new();
    for (krate, deps) in graph {
        let Some(rule) = allowed.get(krate.as_str()) else {
            found.push(format!("{krate} is not in the table of allowed edges (add its row here)"));
            continue;
        };
        for dep in deps.iter().filter(|d| graph.contains_key(*d)) {
            if !rule.contains(&"*") && !rule.contains(&dep.as_str()) {
                found.push(format!("{krate} → {dep} is not allowed"));
            }
        }
    }
    for (external, guarded) in KEPT_OUT {
        for krate in guarded.iter().copied() {
            if let Some(path) = path_to(graph, krate, external) {
                found.push(format!("{external} reaches {krate}: {}", path.join(" → ")));
            }
        }
    }
    found
}

/// A dependency path from `from` to `target` through workspace crates, if there is one.
fn path_to(
    graph: &BTreeMap<String, BTreeSet<String>>,
    from: &str,
    target: &str,
) -> Option<Vec<String>> {
    let mut stack = vec![vec![from.to_string()]];
    let mut seen = BTreeSet::new();
    while let Some(path) = stack.pop() {
        let last = path.last().expect("non-empty").clone();
        let Some(deps) = graph.get(&last) else { continue };
        if deps.contains(target) {
            let mut path = path;
            path.push(target.to_string());
            return Some(path);
        }
        for dep in deps.iter().filter(|d| graph.contains_key(*d) && seen.insert((*d).clone())) {
            let mut next = path.clone();
            next.push(dep.clone());
            stack.push(next);
        }
    }
    None
}

#[test]
fn the_crate_graph_follows_the_table() {
    let graph = declared();
    assert!(graph.len() >= ALLOWED.len(), "workspace crates: {:?}", graph.keys());
    let found = violations(&graph);
    assert!(found.is_empty(), "dependency rules broken:\n{}", found.join("\n"));
}

#[test]
fn a_forbidden_edge_is_caught() {
    let mut graph = declared();
    graph.get_mut("pickfleet-learner").expect("learner").insert("pickfleet-sim".into());
    graph.get_mut("pickfleet-transport").expect("transport").insert("pickfleet-nets".into());
    graph.get_mut("pickfleet-nets").expect("nets").insert("pickfleet-sim".into());
    graph.get_mut("pickfleet-transport-conformance").expect("suite").insert("zenoh".into());
    let found = violations(&graph);
    assert!(
        found.iter().any(|f| f == "pickfleet-learner → pickfleet-sim is not allowed"),
        "{found:?}"
    );
    assert!(
        found.iter().any(|f| f
            .starts_with("tch reaches pickfleet-transport: pickfleet-transport → pickfleet-nets")),
        "{found:?}"
    );
    assert!(
        found.iter().any(|f| f
            == "zenoh reaches pickfleet-transport-conformance: \
                                   pickfleet-transport-conformance → zenoh"),
        "{found:?}"
    );
    for kept_out in ["pickfleet-sim", "rapier3d"] {
        let path = format!("{kept_out} reaches pickfleet-cods: pickfleet-cods → pickfleet-nets");
        assert!(found.iter().any(|f| f.starts_with(&path)), "{kept_out}: {found:?}");
    }
}

/// Each workspace crate's build dependencies and whether it has a build script, from `cargo
/// metadata --no-deps`.
fn build_scripts() -> BTreeMap<String, (BTreeSet<String>, bool)> {
    metadata()["packages"]
        .as_array()
        .expect("packages")
        .iter()
        .map(|p| {
            let build_deps = p["dependencies"]
                .as_array()
                .expect("dependencies")
                .iter()
                .filter(|d| d["kind"].as_str() == Some("build"))
                .map(|d| d["name"].as_str().expect("name").to_string())
                .collect();
            let script = p["targets"].as_array().expect("targets").iter().any(|t| {
                t["kind"].as_array().is_some_and(|k| k.iter().any(|k| k == "custom-build"))
            });
            (p["name"].as_str().expect("name").to_string(), (build_deps, script))
        })
        .collect()
}

/// Every crate that links libtorch (depends on `torch-sys`) has a build script and
/// `pickfleet-torch-rpath` as its build dependency (the script's rpath, which `cargo metadata`
/// then shows as an edge), and no other crate has that build dependency.
#[test]
fn every_torch_crate_gets_its_rpath_from_the_build_support_crate() {
    let graph = declared();
    let scripts = build_scripts();
    let mut torch_crates = 0;
    for (krate, deps) in &graph {
        let (build_deps, script) = &scripts[krate];
        let links_torch = deps.contains("torch-sys");
        let has_support = build_deps.contains("pickfleet-torch-rpath");
        torch_crates += usize::from(links_torch);
        assert_eq!(
            has_support, links_torch,
            "{krate}: torch-sys {links_torch}, build support {has_support}"
        );
        assert!(!links_torch || *script, "{krate} links libtorch without a build script");
    }
    assert!(torch_crates >= 6, "{torch_crates} crates link libtorch");
}
