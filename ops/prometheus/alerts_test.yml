# Unit tests of ops/prometheus/alerts.yml: `promtool test rules ops/prometheus/alerts_test.yml`
# (tests/tests/integration/fleet_alerts.rs runs it). One group per alert: quiet while things are
# well, firing once they are not.
rule_files:
  - alerts.yml

evaluation_interval: 15s

tests:
  - name: learner down
    interval: 15s
    input_series:
      - series: 'up{job="pickfleet-learner",instance="127.0.0.1:9450"}'
        values: '1x8 0x8'
    alert_rule_test:
      - eval_time: 2m
        alertname: PickfleetLearnerDown
        exp_alerts: []
      - eval_time: 3m30s
        alertname: PickfleetLearnerDown
        exp_alerts:
          - exp_labels: { severity: critical, job: pickfleet-learner, instance: "127.0.0.1:9450" }
            exp_annotations:
              summary: "pickfleet learner 127.0.0.1:9450 is not answering scrapes"
              description: "The learner's /metrics endpoint has not answered for 1 minute: the learner process is gone or hung (launch restarts a crashed one)."

  - name: learner stalled, not while starting
    interval: 1m
    input_series:
      # No updates for the first 5 minutes (starting), then 10 minutes of updates, then none.
      - series: 'pickfleet_learner_updates_total{job="pickfleet-learner",instance="127.0.0.1:9450"}'
        values: '0x5 1+1x10 11x20'
    alert_rule_test:
      - eval_time: 5m
        alertname: PickfleetLearnerStalled
        exp_alerts: []
      - eval_time: 20m
        alertname: PickfleetLearnerStalled
        exp_alerts: []
      - eval_time: 27m
        alertname: PickfleetLearnerStalled
        exp_alerts:
          - exp_labels: { severity: critical, job: pickfleet-learner, instance: "127.0.0.1:9450" }
            exp_annotations:
              summary: "pickfleet learner 127.0.0.1:9450 made no update in 10 minutes"
              description: "pickfleet_learner_updates_total has not risen for 10 minutes while the learner answers scrapes: no chunks arrive (actors down, refused or cut off) or every chunk is dropped."

  - name: an actor that was up goes down; a port never used does not alert
    interval: 15s
    input_series:
      - series: 'up{job="pickfleet-actors",instance="127.0.0.1:9451"}'
        values: '1x8 0x8'
      - series: 'up{job="pickfleet-actors",instance="127.0.0.1:9458"}'
        values: '0x16'
    alert_rule_test:
      - eval_time: 2m
        alertname: PickfleetActorDown
        exp_alerts: []
      - eval_time: 3m
        alertname: PickfleetActorDown
        exp_alerts:
          - exp_labels: { severity: warning, job: pickfleet-actors, instance: "127.0.0.1:9451" }
            exp_annotations:
              summary: "pickfleet actor 127.0.0.1:9451 is down"
              description: "An actor that answered scrapes within the last hour has not answered for 30 seconds: it died, hangs or was stopped (launch restarts a crashed one, not one the learner refused)."

  - name: decode errors rising
    interval: 1m
    input_series:
      - series: 'pickfleet_transport_decode_errors_total{job="pickfleet-learner",instance="127.0.0.1:9450",reason="checksum"}'
        values: '0x10 1+1x10'
      - series: 'pickfleet_transport_decode_errors_total{job="pickfleet-learner",instance="127.0.0.1:9450",reason="magic"}'
        values: '0x20'
    alert_rule_test:
      - eval_time: 9m
        alertname: PickfleetDecodeErrors
        exp_alerts: []
      - eval_time: 15m
        alertname: PickfleetDecodeErrors
        exp_alerts:
          - exp_labels: { severity: warning, job: pickfleet-learner, instance: "127.0.0.1:9450" }
            exp_annotations:
              summary: "127.0.0.1:9450 keeps refusing undecodable frames"
              description: "5 frames in the last 5 minutes did not decode (pickfleet_transport_decode_errors_total, by reason): a peer of another build, a damaged link or someone else writing to the fleet's keys."

  - name: refused peers alert at once, unannounced chunks only when they last
    interval: 1m
    input_series:
      - series: 'pickfleet_transport_refused_total{job="pickfleet-learner",instance="127.0.0.1:9450",reason="cods"}'
        values: '0x5 1x10'
      # A learner restart at minute 2: unannounced chunks for a moment, then none.
      - series: 'pickfleet_transport_refused_total{job="pickfleet-learner",instance="127.0.0.1:9450",reason="unannounced"}'
        values: '0 0 3 3x20'
    alert_rule_test:
      - eval_time: 4m
        alertname: PickfleetPeersRefused
        exp_alerts: []
      - eval_time: 6m
        alertname: PickfleetPeersRefused
        exp_alerts:
          - exp_labels: { severity: warning, job: pickfleet-learner, instance: "127.0.0.1:9450", reason: cods }
            exp_annotations:
              summary: "the learner 127.0.0.1:9450 refused actors or chunks (cods)"
              description: "1 Hellos or chunks refused in the last 5 minutes for reason cods: an actor runs with another camera resolution, policy, CODs file, environment ([sim]) or pickfleet build (it exits with code 3), sends chunks of other sizes, or a peer sends frames claiming another actor's id, ids out of range, frames too large or frames repeating a stream number (sequence)."
      - eval_time: 6m
        alertname: PickfleetUnannouncedChunks
        exp_alerts: []

  - name: unannounced chunks for a long time
    interval: 1m
    input_series:
      - series: 'pickfleet_transport_refused_total{job="pickfleet-learner",instance="127.0.0.1:9450",reason="unannounced"}'
        values: '0+10x20'
    alert_rule_test:
      - eval_time: 3m
        alertname: PickfleetUnannouncedChunks
        exp_alerts: []
      - eval_time: 10m
        alertname: PickfleetUnannouncedChunks
        exp_alerts:
          - exp_labels: { severity: warning, job: pickfleet-learner, instance: "127.0.0.1:9450" }
            exp_annotations:
              summary: "the learner 127.0.0.1:9450 keeps getting chunks from actors that did not say Hello"
              description: "Chunks without an accepted Hello for 5 minutes: normal for a few seconds after the learner restarts, not for longer (an actor of an old build, or a peer that is not an actor)."

  - name: policy lag high
    interval: 1m
    input_series:
      # 10 chunks a minute; for the first 15 minutes all at lag 1, then all at lag 7.
      - series: 'pickfleet_learner_policy_lag_bucket{job="pickfleet-learner",instance="127.0.0.1:9450",le="1.0"}'
        values: '0+10x15 150x30'
      - series: 'pickfleet_learner_policy_lag_bucket{job="pickfleet-learner",instance="127.0.0.1:9450",le="4.0"}'
        values: '0+10x15 150x30'
      - series: 'pickfleet_learner_policy_lag_bucket{job="pickfleet-learner",instance="127.0.0.1:9450",le="8.0"}'
        values: '0+10x45'
      - series: 'pickfleet_learner_policy_lag_bucket{job="pickfleet-learner",instance="127.0.0.1:9450",le="+Inf"}'
        values: '0+10x45'
    alert_rule_test:
      - eval_time: 14m
        alertname: PickfleetPolicyLagHigh
        exp_alerts: []
      - eval_time: 40m
        alertname: PickfleetPolicyLagHigh
        exp_alerts:
          - exp_labels: { severity: warning, job: pickfleet-learner, instance: "127.0.0.1:9450" }
            exp_annotations:
              summary: "policy lag at 127.0.0.1:9450 is high (p90 7.6 versions)"
              description: "90 % of the chunks were collected with weights more than 4 versions (the default learner.max_policy_lag) behind the learner for 10 minutes: actors do not take new weights in time, or too many actors for one learner; lagging chunks are dropped (pickfleet_learner_samples_dropped_total)."

  - name: memory growing, flat memory quiet
    interval: 5m
    input_series:
      # 400 MB, then +20 MB every 5 minutes from the first hour on.
      - series: 'process_resident_memory_bytes{job="pickfleet-actors",instance="127.0.0.1:9451"}'
        values: '400000000x12 400000000+20000000x24'
      - series: 'process_resident_memory_bytes{job="pickfleet-learner",instance="127.0.0.1:9450"}'
        values: '900000000x36'
    alert_rule_test:
      - eval_time: 60m
        alertname: PickfleetMemoryGrowing
        exp_alerts: []
      - eval_time: 2h
        alertname: PickfleetMemoryGrowing
        exp_alerts:
          - exp_labels: { severity: warning, job: pickfleet-actors, instance: "127.0.0.1:9451" }
            exp_annotations:
              summary: "127.0.0.1:9451 uses 10 % more memory than an hour ago"
              description: "The resident memory of pickfleet-actors at 127.0.0.1:9451 grew by more than 10 % in an hour and stayed there for 15 minutes: a leak (a fleet's processes should stay flat after their first minutes)."

  - name: a failing checkpoint save alerts at once, per kind, and clears when saves succeed again
    interval: 1m
    input_series:
      # The disk fills at minute 5: every save (one a minute) fails until minute 10.
      - series: 'pickfleet_learner_checkpoint_failures_total{job="pickfleet-learner",instance="127.0.0.1:9450",kind="disk_full"}'
        values: '0x5 1+1x5 6x30'
      - series: 'pickfleet_learner_checkpoint_failures_total{job="pickfleet-learner",instance="127.0.0.1:9450",kind="io"}'
        values: '0x40'
    alert_rule_test:
      - eval_time: 4m
        alertname: PickfleetCheckpointFailing
        exp_alerts: []
      - eval_time: 8m
        alertname: PickfleetCheckpointFailing
        exp_alerts:
          - exp_labels: { severity: critical, job: pickfleet-learner, instance: "127.0.0.1:9450", kind: disk_full }
            exp_annotations:
              summary: "the learner 127.0.0.1:9450 cannot write checkpoints (disk_full)"
              description: "3 checkpoint saves failed in the last 15 minutes (disk_full: disk_full, quota, read_only, permission or io). Training goes on, but a restart resumes from the last checkpoint that was written: free space on checkpoint.dir's volume (the learner's log names the error once per kind)."
      - eval_time: 30m
        alertname: PickfleetCheckpointFailing
        exp_alerts: []

  - name: chunks lost on the way alert at once and clear five minutes later
    interval: 1m
    input_series:
      # A silent cut at minute 6: the next frames show 40 numbers missing.
      - series: 'pickfleet_transport_lost_total{job="pickfleet-learner",instance="127.0.0.1:9450"}'
        values: '0x5 40x30'
    alert_rule_test:
      - eval_time: 4m
        alertname: PickfleetChunksLost
        exp_alerts: []
      - eval_time: 8m
        alertname: PickfleetChunksLost
        exp_alerts:
          - exp_labels: { severity: warning, job: pickfleet-learner, instance: "127.0.0.1:9450" }
            exp_annotations:
              summary: "the learner 127.0.0.1:9450 lost chunks on the way"
              description: "40 trajectory frames the actors sent in the last 5 minutes never reached the learner (gaps in each actor's stream numbers, pickfleet_transport_lost_total): a link that loses data or was cut silently. Training goes on without those steps."
      - eval_time: 30m
        alertname: PickfleetChunksLost
        exp_alerts: []
