#!/usr/bin/env bash
# The fleet's certificates for ops/k8s/ (the Secrets of base/kustomization.yaml), with
# `pickfleet certs`: the CA, the learner (named for the Service the actors dial), actor-0 …
# actor-(MAX_ACTORS-1), evaluator-0 and the router of router/. Files already there are kept
# (`certs` never overwrites), so running it again only adds what is missing.
#   ops/k8s/make-certs.sh [NAMESPACE]        (default pickfleet; the certificates name
#                                             pickfleet-learner.NAMESPACE.svc…)
# PICKFLEET (the binary, default: pickfleet on PATH), CERTS_DIR (default ops/k8s/base/certs) and
# MAX_ACTORS (default 16, transport.max_actors in base/config.yaml) override.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
namespace="${1:-pickfleet}"
pickfleet="${PICKFLEET:-pickfleet}"
dir="${CERTS_DIR:-$here/base/certs}"
max_actors="${MAX_ACTORS:-16}"
mkdir -p "$dir"

hosts() {
  # The names a pod dials a Service by: short, namespaced and fully qualified.
  printf -- '--host\n%s\n--host\n%s.%s.svc\n--host\n%s.%s.svc.cluster.local\n' "$1" "$1" "$namespace" "$1" "$namespace"
}
issue() {
  local name="$1"; shift
  if [ -e "$dir/$name.pem" ] || [ -e "$dir/$name.key" ]; then
    echo "make-certs: keeping $dir/$name.pem" >&2
    return
  fi
  "$pickfleet" certs issue "$name" --dir "$dir" "$@"
}

[ -e "$dir/ca.pem" ] || "$pickfleet" certs init --dir "$dir"
mapfile -t learner_hosts < <(hosts pickfleet-learner)
issue learner "${learner_hosts[@]}"
mapfile -t router_hosts < <(hosts pickfleet-router)
issue router "${router_hosts[@]}"
for ((i = 0; i < max_actors; i++)); do issue "actor-$i"; done
issue evaluator-0
echo "make-certs: certificates in $dir (keep ca.key safe: it is not put into the cluster)" >&2
