# pickfleet on Kubernetes through a zenoh router (docs/cluster.md): the base (../base) plus a zenohd
# Deployment and Service; the learner, the actors and the evaluator become the router's clients
# and the router enforces the fleet's access-control list (zenohd.json5).
#   ops/k8s/make-certs.sh && kubectl apply -k ops/k8s/router
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: pickfleet
resources:
  - ../base
  - router.yaml
configMapGenerator:
  - name: pickfleet-zenohd
    files:
      - zenohd.json5
patches:
  - path: learner-client.yaml
  - path: actors-client.yaml
  - path: evaluator-client.yaml
