# Scrapes a local pickfleet fleet started with `pickfleet launch` on the default metrics ports:
# the learner on metrics.port (9450), actor i on 9451 + i, evaluator k on
# 9450 + 1 + transport.max_actors (16) + k = 9467 + k. Run:
#   prometheus --config.file=ops/prometheus/prometheus.yml
global:
  scrape_interval: 5s
  evaluation_interval: 5s

# Alerts (learner down or stalled, an actor down, decode errors, refused peers, policy lag,
# memory growth): see docs/fleet.md ("Alerts"). Paths are relative to this file.
rule_files:
  - alerts.yml

scrape_configs:
  - job_name: pickfleet-learner
    static_configs:
      - targets: ["127.0.0.1:9450"]
        labels: { role: learner }
  - job_name: pickfleet-actors
    static_configs:
      - targets:
          - "127.0.0.1:9451"
          - "127.0.0.1:9452"
          - "127.0.0.1:9453"
          - "127.0.0.1:9454"
          - "127.0.0.1:9455"
          - "127.0.0.1:9456"
          - "127.0.0.1:9457"
          - "127.0.0.1:9458"
        labels: { role: actor }
  - job_name: pickfleet-evaluators
    static_configs:
      - targets: ["127.0.0.1:9467"]
        labels: { role: evaluator }
