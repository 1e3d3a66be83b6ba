//! The zenoh backend's security: the mutual-TLS settings of every session
//! (`[transport.zenoh.tls]`) and the learner's access-control list.
//!
//! With TLS, a peer is admitted only with a certificate the fleet's CA signed; its common name
//! says what it is (`pickfleet certs issue actor-3`). The learner's list then lets each peer do
//! exactly what the fleet protocol needs of it and denies everything else (zenoh's default
//! permission is deny):
//!
//! | peer | what arrives from it (ingress) | what the learner sends it (egress) |
//! |---|---|---|
//! | `actor-N` | put on `traj/N` (Hello, chunks); liveliness token `alive/actor/N`; subscriber on `weights` and `control/N`; query on `weights` | put on `weights` and `control/N`; reply on `weights`; the declarations of its `traj/*` subscriber, `weights` queryable and `alive/**` liveliness subscriber |
//! | `evaluator-N` | liveliness token `alive/evaluator/N`; subscriber on `weights`; query on `weights` | put and reply on `weights`; the declaration of the `weights` queryable |
//!
//! So an actor cannot put on another actor's key or on the weights, cannot answer weight
//! queries, and a peer with any other name (the learner's own certificate, a typo) gets nothing.
//! The list is the learner's in peer-to-peer fleets; through a `zenohd` router the router is
//! the one to enforce it (`pickfleet certs router-config` writes the router's, with the learner trusted).

use pickfleet_config::TransportConfig;
use pickfleet_transport::TransportError;
use serde_json::{Value, json};

/// Evaluator ids the learner's list admits (`fleet.evaluators` is at most 4).
pub const MAX_EVALUATORS: u32 = 4;

/// The zenoh config settings (key, JSON5 value) that turn mutual TLS on for the process named
/// `name` (`learner`, `actor-3`, `evaluator-0`), or none without TLS. `{name}` in a file's path
/// stands for it, so one config serves every process (`certs/{name}.pem`). Each file must be
/// readable: an error names the config key and the path.
pub(crate) fn tls_settings(
    config: &TransportConfig,
    name: &str,
) -> Result<Vec<(&'static str, String)>, TransportError> {
    let tls = &config.zenoh.tls;
    if !tls.enabled() {
        return Ok(Vec::new());
    }
    crate::tls_keys::install(tls.key_update_records);
    let certificate = tls.certificate.replace("{name}", name);
    let private_key = tls.private_key.replace("{name}", name);
    for (key, path) in [
        ("transport.zenoh.tls.root_ca", &tls.root_ca),
        ("transport.zenoh.tls.certificate", &certificate),
        ("transport.zenoh.tls.private_key", &private_key),
    ] {
        if let Err(e) = std::fs::File::open(path) {
            return Err(TransportError::Backend {
                backend: "zenoh",
                operation: format!("reading {key} `{path}`"),
                reason: e.to_string(),
            });
        }
    }
    let quoted = |s: &str| format!("{s:?}");
    Ok(vec![
        ("transport/link/tls/root_ca_certificate", quoted(&tls.root_ca)),
        // The same certificate and key whether this side listens or dials.
        ("transport/link/tls/listen_certificate", quoted(&certificate)),
        ("transport/link/tls/listen_private_key", quoted(&private_key)),
        ("transport/link/tls/connect_certificate", quoted(&certificate)),
        ("transport/link/tls/connect_private_key", quoted(&private_key)),
        ("transport/link/tls/enable_mtls", "true".into()),
        ("transport/link/tls/verify_name_on_connect", tls.verify_name.to_string()),
    ])
}

/// Every message kind zenoh's access control knows.
const ALL_MESSAGES: [&str; 9] = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
];

/// The `access_control` section for a fleet of `max_actors` actors under `key_prefix` (the
/// table in this module's docs). The learner enforces it with `trusted` empty; a router with
/// `trusted = ["learner"]`: the peers named there may do anything under the prefix.
pub fn fleet_access_control(key_prefix: &str, max_actors: u32, trusted: &[&str]) -> Value {
    let k = |suffix: &str| format!("{key_prefix}/{suffix}");
    let rule = |id: String, flow: &str, messages: &[&str], keys: Vec<String>| {
        json!({
            "id": id, "flows": [flow], "messages": messages,
            "key_exprs": keys, "permission": "allow",
        })
    };
    let mut rules = vec![
        rule("weights-in".into(), "ingress", &["declare_subscriber", "query"], vec![k("weights")]),
        rule(
            "weights-out".into(),
            "egress",
            &["put", "reply", "declare_queryable"],
            vec![k("weights")],
        ),
        rule(
            "learner-declarations-out".into(),
            "egress",
            &["declare_subscriber", "declare_liveliness_subscriber"],
            vec![k("traj/*"), k("alive/**")],
        ),
    ];
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    for id in 0..max_actors {
        let name = format!("actor-{id}");
        rules.push(rule(
            format!("{name}-in-put"),
            "ingress",
            &["put"],
            vec![k(&format!("traj/{id}"))],
        ));
        rules.push(rule(
            format!("{name}-in-token"),
            "ingress",
            &["liveliness_token"],
            vec![k(&format!("alive/actor/{id}"))],
        ));
        rules.push(rule(
            format!("{name}-in-control"),
            "ingress",
            &["declare_subscriber"],
            vec![k(&format!("control/{id}"))],
        ));
        rules.push(rule(
            format!("{name}-out-control"),
            "egress",
            &["put"],
            vec![k(&format!("control/{id}"))],
        ));
        subjects.push(json!({ "id": name, "cert_common_names": [name] }));
        policies.push(json!({
            "id": name,
            "subjects": [name],
            "rules": [
                "weights-in", "weights-out", "learner-declarations-out",
                format!("{name}-in-put"), format!("{name}-in-token"),
                format!("{name}-in-control"), format!("{name}-out-control"),
            ],
        }));
    }
    if !trusted.is_empty() {
        rules.push(rule("trusted".into(), "ingress", &ALL_MESSAGES, vec![k("**")]));
        rules.push(rule("trusted-out".into(), "egress", &ALL_MESSAGES, vec![k("**")]));
    }
    for name in trusted {
        subjects.push(json!({ "id": name, "cert_common_names": [name] }));
        policies
            .push(json!({ "id": name, "subjects": [name], "rules": ["trusted", "trusted-out"] }));
    }
    for id in 0..MAX_EVALUATORS {
        let name = format!("evaluator-{id}");
        rules.push(rule(
            format!("{name}-in-token"),
            "ingress",
            &["liveliness_token"],
            vec![k(&format!("alive/evaluator/{id}"))],
        ));
        subjects.push(json!({ "id": name, "cert_common_names": [name] }));
        policies.push(json!({
            "id": name,
            "subjects": [name],
            "rules": ["weights-in", "weights-out", format!("{name}-in-token")],
        }));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn allowed(acl: &Value, subject: &str, flow: &str, message: &str, key: &str) -> bool {
        let policy = acl["policies"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["subjects"][0] == subject)
            .expect("a policy for the subject");
        let rules: Vec<&Value> = acl["rules"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|r| policy["rules"].as_array().unwrap().contains(&r["id"]))
            .collect();
        rules.iter().any(|r| {
            r["flows"].as_array().unwrap().iter().any(|f| f == flow)
                && r["messages"].as_array().unwrap().iter().any(|m| m == message)
                && r["key_exprs"].as_array().unwrap().iter().any(|k| k == key)
        })
    }

    #[test]
    fn an_actor_may_put_only_on_its_own_trajectory_key() {
        let acl = fleet_access_control("fleet", 4, &[]);
        assert!(allowed(&acl, "actor-2", "ingress", "put", "fleet/traj/2"));
        assert!(!allowed(&acl, "actor-2", "ingress", "put", "fleet/traj/1"));
        assert!(!allowed(&acl, "actor-2", "ingress", "put", "fleet/weights"));
        assert!(!allowed(&acl, "actor-2", "ingress", "declare_queryable", "fleet/weights"));
        assert!(allowed(&acl, "actor-2", "ingress", "query", "fleet/weights"));
        assert!(allowed(&acl, "actor-2", "egress", "put", "fleet/control/2"));
        assert!(!allowed(&acl, "actor-2", "egress", "put", "fleet/control/3"));
        assert!(!allowed(&acl, "evaluator-0", "ingress", "put", "fleet/traj/0"));
        assert!(allowed(&acl, "evaluator-0", "egress", "reply", "fleet/weights"));
        let router = fleet_access_control("fleet", 4, &["learner"]);
        assert!(allowed(&router, "learner", "ingress", "put", "fleet/**"));
        assert!(!allowed(&router, "actor-0", "ingress", "put", "fleet/**"));
    }

    #[test]
    fn rule_and_subject_ids_are_unique_and_policies_name_existing_ones() {
        let acl = fleet_access_control("p", 16, &["learner"]);
        let ids = |section: &str| -> Vec<String> {
            acl[section].as_array().unwrap().iter().map(|v| v["id"].to_string()).collect()
        };
        for section in ["rules", "subjects", "policies"] {
            let mut all = ids(section);
            let n = all.len();
            all.sort();
            all.dedup();
            assert_eq!(all.len(), n, "{section} ids repeat");
        }
        let rules = ids("rules");
        for policy in acl["policies"].as_array().unwrap() {
            for rule in policy["rules"].as_array().unwrap() {
                assert!(rules.contains(&rule.to_string()), "{rule} is not a rule");
            }
        }
    }

    #[test]
    fn the_access_control_list_is_a_valid_zenoh_config() {
        let mut config = zenoh::Config::default();
        let acl = fleet_access_control("pickfleet", 3, &["learner"]);
        config.insert_json5("access_control", &acl.to_string()).expect("zenoh accepts the list");
    }
}
