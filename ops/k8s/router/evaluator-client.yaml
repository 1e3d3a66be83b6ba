# The evaluator as a client of the router.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: pickfleet-evaluator
spec:
  template:
    spec:
      containers:
        - name: evaluator
          args:
            - evaluator
            - --id
            - "0"
            - --config
            - /etc/pickfleet/config/cluster.toml
            - --set
            - transport.zenoh.mode=client
            - --set
            - transport.zenoh.connect=["tls/pickfleet-router:7447"]
