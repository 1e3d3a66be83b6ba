# Prometheus scrape jobs for the fleet of ops/k8s/ (docs/cluster.md): merge these into the
# scrape_configs of a Prometheus that runs in the cluster (its service account may list pods in
# the pickfleet namespace). Pods are found by Kubernetes service discovery and kept when they
# carry the fleet's `prometheus.io/scrape: "true"` annotation; each is scraped on its container
# port named `metrics` (the port the `prometheus.io/port` annotation gives) at
# `prometheus.io/path`. The job names are those of ops/prometheus/prometheus.yml, so
# ops/prometheus/alerts.yml and the Grafana dashboard (ops/grafana/) work unchanged.
scrape_configs:
  - job_name: pickfleet-learner
    kubernetes_sd_configs:
      - role: pod
        namespaces: { names: [pickfleet] }
    relabel_configs:
      - source_labels: [__meta_kubernetes_pod_label_app_kubernetes_io_name]
        regex: pickfleet-learner
        action: keep
      - source_labels: [__meta_kubernetes_pod_annotation_prometheus_io_scrape]
        regex: "true"
        action: keep
      - source_labels: [__meta_kubernetes_pod_container_port_name]
        regex: metrics
        action: keep
      - source_labels: [__meta_kubernetes_pod_annotation_prometheus_io_path]
        regex: (.+)
        target_label: __metrics_path__
      - source_labels: [__meta_kubernetes_pod_name]
        target_label: pod
      - target_label: role
        replacement: learner
  - job_name: pickfleet-actors
    kubernetes_sd_configs:
      - role: pod
        namespaces: { names: [pickfleet] }
    relabel_configs:
      - source_labels: [__meta_kubernetes_pod_label_app_kubernetes_io_name]
        regex: pickfleet-actor
        action: keep
      - source_labels: [__meta_kubernetes_pod_annotation_prometheus_io_scrape]
        regex: "true"
        action: keep
      - source_labels: [__meta_kubernetes_pod_container_port_name]
        regex: metrics
        action: keep
      - source_labels: [__meta_kubernetes_pod_annotation_prometheus_io_path]
        regex: (.+)
        target_label: __metrics_path__
      - source_labels: [__meta_kubernetes_pod_name]
        target_label: pod
      - target_label: role
        replacement: actor
  - job_name: pickfleet-evaluators
    kubernetes_sd_configs:
      - role: pod
        namespaces: { names: [pickfleet] }
    relabel_configs:
      - source_labels: [__meta_kubernetes_pod_label_app_kubernetes_io_name]
        regex: pickfleet-evaluator
        action: keep
      - source_labels: [__meta_kubernetes_pod_annotation_prometheus_io_scrape]
        regex: "true"
        action: keep
      - source_labels: [__meta_kubernetes_pod_container_port_name]
        regex: metrics
        action: keep
      - source_labels: [__meta_kubernetes_pod_annotation_prometheus_io_path]
        regex: (.+)
        target_label: __metrics_path__
      - source_labels: [__meta_kubernetes_pod_name]
        target_label: pod
      - target_label: role
        replacement: evaluator
