# The learner as a client of the router (it then enforces no access list itself: the router does).
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: pickfleet-learner
spec:
  template:
    spec:
      containers:
        - name: learner
          args:
            - launch
            - --role
            - learner
            - --resume
            - --config
            - /etc/pickfleet/config/cluster.toml
            - --set
            - transport.zenoh.mode=client
            - --set
            - transport.zenoh.connect=["tls/pickfleet-router:7447"]
