# The actors as clients of the router.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: pickfleet-actor
spec:
  template:
    spec:
      containers:
        - name: actor
          args:
            - >-
              exec pickfleet launch --role actors --actors 1 --first-id "$ACTOR_ID"
              --connect tls/pickfleet-router:7447
              --config /etc/pickfleet/config/cluster.toml
              --set transport.zenoh.mode=client
              --set "metrics.port=$((9450 - ACTOR_ID))"
