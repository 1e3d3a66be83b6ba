# Who may open a connection to the fleet's pods (docs/cluster.md, "Network"). Every pickfleet pod
# is selected here, so anything not admitted below is refused: the learner's zenoh port admits
# only the fleet's own pods (label app.kubernetes.io/part-of: pickfleet, in this namespace), every
# metrics port only Prometheus. Needs a network plugin that enforces NetworkPolicy (without one
# these are accepted and do nothing). Prometheus is taken to run as pods labelled
# app.kubernetes.io/name: prometheus in the namespace `monitoring`: change the two selectors of
# each `prometheus` rule to where yours runs. Outgoing traffic is not restricted.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: pickfleet-learner
  labels:
    app.kubernetes.io/part-of: pickfleet
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: pickfleet-learner
  policyTypes: [Ingress]
  ingress:
    # The actors and the evaluator dial tls/pickfleet-learner:7447.
    - from:
        - podSelector:
            matchLabels:
              app.kubernetes.io/part-of: pickfleet
      ports:
        - port: zenoh
          protocol: TCP
    # Prometheus scrapes the metrics port.
    - from:
        - namespaceSelector:
            matchLabels:
              kubernetes.io/metadata.name: monitoring
          podSelector:
            matchLabels:
              app.kubernetes.io/name: prometheus
      ports:
        - port: metrics
          protocol: TCP
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  # Actors and evaluators listen on nothing but their metrics.
  name: pickfleet-metrics-only
  labels:
    app.kubernetes.io/part-of: pickfleet
spec:
  podSelector:
    matchExpressions:
      - key: app.kubernetes.io/name
        operator: In
        values: [pickfleet-actor, pickfleet-evaluator]
  policyTypes: [Ingress]
  ingress:
    # Prometheus scrapes the metrics port.
    - from:
        - namespaceSelector:
            matchLabels:
              kubernetes.io/metadata.name: monitoring
          podSelector:
            matchLabels:
              app.kubernetes.io/name: prometheus
      ports:
        - port: metrics
          protocol: TCP
