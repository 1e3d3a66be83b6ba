# Alerting rules for a pickfleet fleet, loaded by ops/prometheus/prometheus.yml (rule_files).
# Unit tests: ops/prometheus/alerts_test.yml (`promtool test rules ops/prometheus/alerts_test.yml`,
# run by the integration tests); docs/fleet.md ("Alerts") lists each alert.
#
# Jobs as in prometheus.yml: `pickfleet-learner` (the learner) and `pickfleet-actors` (every
# actor port, used or not: an actor counts as down only if it was up in the last hour).
groups:
  - name: pickfleet
    rules:
      - alert: PickfleetLearnerDown
        expr: up{job="pickfleet-learner"} == 0
        for: 1m
        labels:
          severity: critical
        annotations:
          summary: "pickfleet learner {{ $labels.instance }} is not answering scrapes"
          description: "The learner's /metrics endpoint has not answered for 1 minute: the learner process is gone or hung (launch restarts a crashed one)."

      - alert: PickfleetLearnerStalled
        # The second term keeps it quiet during a learner's first 10 minutes (no sample then).
        expr: changes(pickfleet_learner_updates_total[10m]) == 0 and on (job, instance) (pickfleet_learner_updates_total offset 10m) >= 0
        for: 1m
        labels:
          severity: critical
        annotations:
          summary: "pickfleet learner {{ $labels.instance }} made no update in 10 minutes"
          description: "pickfleet_learner_updates_total has not risen for 10 minutes while the learner answers scrapes: no chunks arrive (actors down, refused or cut off) or every chunk is dropped."

      - alert: PickfleetActorDown
        expr: up{job="pickfleet-actors"} == 0 and on (job, instance) max_over_time(up{job="pickfleet-actors"}[1h]) == 1
        for: 30s
        labels:
          severity: warning
        annotations:
          summary: "pickfleet actor {{ $labels.instance }} is down"
          description: "An actor that answered scrapes within the last hour has not answered for 30 seconds: it died, hangs or was stopped (launch restarts a crashed one, not one the learner refused)."

      - alert: PickfleetDecodeErrors
        expr: sum by (job, instance) (increase(pickfleet_transport_decode_errors_total[5m])) > 0
        for: 2m
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.instance }} keeps refusing undecodable frames"
          description: "{{ $value }} frames in the last 5 minutes did not decode (pickfleet_transport_decode_errors_total, by reason): a peer of another build, a damaged link or someone else writing to the fleet's keys."

      - alert: PickfleetPeersRefused
        expr: sum by (job, instance, reason) (increase(pickfleet_transport_refused_total{reason!="unannounced"}[5m])) > 0
        for: 0s
        labels:
          severity: warning
        annotations:
          summary: "the learner {{ $labels.instance }} refused actors or chunks ({{ $labels.reason }})"
          description: "{{ $value }} Hellos or chunks refused in the last 5 minutes for reason {{ $labels.reason }}: an actor runs with another camera resolution, policy, CODs file, environment ([sim]) or pickfleet build (it exits with code 3), sends chunks of other sizes, or a peer sends frames claiming another actor's id, ids out of range, frames too large or frames repeating a stream number (sequence)."

      - alert: PickfleetChunksLost
        expr: sum by (job, instance) (increase(pickfleet_transport_lost_total[5m])) > 0
        for: 0s
        labels:
          severity: warning
        annotations:
          summary: "the learner {{ $labels.instance }} lost chunks on the way"
          description: "{{ $value }} trajectory frames the actors sent in the last 5 minutes never reached the learner (gaps in each actor's stream numbers, pickfleet_transport_lost_total): a link that loses data or was cut silently. Training goes on without those steps."

      - alert: PickfleetUnannouncedChunks
        expr: sum by (job, instance) (increase(pickfleet_transport_refused_total{reason="unannounced"}[5m])) > 0
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "the learner {{ $labels.instance }} keeps getting chunks from actors that did not say Hello"
          description: "Chunks without an accepted Hello for 5 minutes: normal for a few seconds after the learner restarts, not for longer (an actor of an old build, or a peer that is not an actor)."

      - alert: PickfleetCheckpointFailing
        expr: sum by (job, instance, kind) (increase(pickfleet_learner_checkpoint_failures_total[15m])) > 0
        for: 0s
        labels:
          severity: critical
        annotations:
          summary: "the learner {{ $labels.instance }} cannot write checkpoints ({{ $labels.kind }})"
          description: "{{ $value }} checkpoint saves failed in the last 15 minutes ({{ $labels.kind }}: disk_full, quota, read_only, permission or io). Training goes on, but a restart resumes from the last checkpoint that was written: free space on checkpoint.dir's volume (the learner's log names the error once per kind)."

      - alert: PickfleetPolicyLagHigh
        expr: histogram_quantile(0.9, sum by (job, instance, le) (rate(pickfleet_learner_policy_lag_bucket[10m]))) > 4
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "policy lag at {{ $labels.instance }} is high (p90 {{ $value }} versions)"
          description: "90 % of the chunks were collected with weights more than 4 versions (the default learner.max_policy_lag) behind the learner for 10 minutes: actors do not take new weights in time, or too many actors for one learner; lagging chunks are dropped (pickfleet_learner_samples_dropped_total)."

      - alert: PickfleetMemoryGrowing
        expr: avg_over_time(process_resident_memory_bytes{job=~"pickfleet-.*"}[5m]) > 1.1 * avg_over_time(process_resident_memory_bytes{job=~"pickfleet-.*"}[5m] offset 1h)
        for: 15m
        labels:
          severity: warning
        annotations:
          summary: "{{ $labels.instance }} uses 10 % more memory than an hour ago"
          description: "The resident memory of {{ $labels.job }} at {{ $labels.instance }} grew by more than 10 % in an hour and stayed there for 15 minutes: a leak (a fleet's processes should stay flat after their first minutes)."
