# pickfleet on Kubernetes, peer to peer over mutual TLS (docs/cluster.md):
#   ops/k8s/make-certs.sh                # once: the CA and every certificate, in ops/k8s/base/certs/
#   kubectl apply -k ops/k8s/base        # namespace pickfleet; ../router for the variant with a zenohd router
#   kubectl -n pickfleet scale statefulset pickfleet-actor --replicas=8
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: pickfleet
resources:
  - namespace.yaml
  - learner.yaml
  - actors.yaml
  - evaluator.yaml
  - network-policy.yaml
# The settings every pod reads (cluster.toml). Generated, so its name carries a hash of the file:
# an edit gives a new ConfigMap and rolls every pod that mounts it.
configMapGenerator:
  - name: pickfleet-config
    files:
      - cluster.toml
# The image ops/docker/Dockerfile builds; point it at your registry here, e.g.
#   images: [{name: pickfleet, newName: registry.example.com/pickfleet, newTag: 0.1.0}]
# The certificates (ops/k8s/base/certs/, written by make-certs.sh, git-ignored) as one Secret per
# role: each pod gets ca.pem and its role's pairs only (ca.key stays out of the cluster).
secretGenerator:
  - name: pickfleet-learner-tls
    files:
      - certs/ca.pem
      - certs/learner.pem
      - certs/learner.key
  - name: pickfleet-actor-tls
    files:
      - certs/ca.pem
      - certs/actor-0.pem
      - certs/actor-0.key
      - certs/actor-1.pem
      - certs/actor-1.key
      - certs/actor-2.pem
      - certs/actor-2.key
      - certs/actor-3.pem
      - certs/actor-3.key
      - certs/actor-4.pem
      - certs/actor-4.key
      - certs/actor-5.pem
      - certs/actor-5.key
      - certs/actor-6.pem
      - certs/actor-6.key
      - certs/actor-7.pem
      - certs/actor-7.key
      - certs/actor-8.pem
      - certs/actor-8.key
      - certs/actor-9.pem
      - certs/actor-9.key
      - certs/actor-10.pem
      - certs/actor-10.key
      - certs/actor-11.pem
      - certs/actor-11.key
      - certs/actor-12.pem
      - certs/actor-12.key
      - certs/actor-13.pem
      - certs/actor-13.key
      - certs/actor-14.pem
      - certs/actor-14.key
      - certs/actor-15.pem
      - certs/actor-15.key
  - name: pickfleet-evaluator-tls
    files:
      - certs/ca.pem
      - certs/evaluator-0.pem
      - certs/evaluator-0.key
  # Used by router/ only.
  - name: pickfleet-router-tls
    files:
      - certs/ca.pem
      - certs/router.pem
      - certs/router.key
