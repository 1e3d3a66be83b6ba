# Grafana data source for the Prometheus of ops/prometheus/prometheus.yml.
apiVersion: 1
datasources:
  - name: Prometheus
    uid: pickfleet-prometheus
    type: prometheus
    access: proxy
    url: http://127.0.0.1:9090
    isDefault: true
