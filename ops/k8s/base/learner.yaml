# The learner: one pod (`pickfleet launch --role learner --resume`), its checkpoints on a
# persistent volume, so a rescheduled or restarted learner continues from its newest checkpoint.
# Peer to peer: it listens for zenoh over mutual TLS on 7447 and enforces the fleet's access list.
apiVersion: v1
kind: Service
metadata:
  name: pickfleet-learner
  labels:
    app.kubernetes.io/name: pickfleet-learner
    app.kubernetes.io/part-of: pickfleet
spec:
  # The endpoint the actors and the evaluator dial: tls/pickfleet-learner:7447 (the learner's
  # certificate names this host: make-certs.sh).
  selector:
    app.kubernetes.io/name: pickfleet-learner
  ports:
    - name: zenoh
      port: 7447
      targetPort: zenoh
      protocol: TCP
    - name: metrics
      port: 9450
      targetPort: metrics
      protocol: TCP
---
apiVersion: v1
kind: Service
metadata:
  # The StatefulSet's governing Service (stable DNS name pickfleet-learner-0.pickfleet-learner-pods).
  name: pickfleet-learner-pods
  labels:
    app.kubernetes.io/name: pickfleet-learner
    app.kubernetes.io/part-of: pickfleet
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: pickfleet-learner
  ports:
    - name: zenoh
      port: 7447
      targetPort: zenoh
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: pickfleet-learner
  labels:
    app.kubernetes.io/name: pickfleet-learner
    app.kubernetes.io/part-of: pickfleet
spec:
  # Exactly one learner per fleet.
  replicas: 1
  serviceName: pickfleet-learner-pods
  selector:
    matchLabels:
      app.kubernetes.io/name: pickfleet-learner
  template:
    metadata:
      labels:
        app.kubernetes.io/name: pickfleet-learner
        app.kubernetes.io/part-of: pickfleet
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9450"
        prometheus.io/path: /metrics
    spec:
      # Longer than fleet.shutdown_grace_secs (60): SIGTERM makes the learner write a final
      # checkpoint before it exits.
      terminationGracePeriodSeconds: 90
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: learner
          image: pickfleet:0.1.0
          command: ["pickfleet"]
          args:
            - launch
            - --role
            - learner
            - --resume
            - --config
            - /etc/pickfleet/config/cluster.toml
            - --set
            - transport.zenoh.listen=["tls/0.0.0.0:7447"]
          ports:
            - name: zenoh
              containerPort: 7447
            - name: metrics
              containerPort: 9450
          resources:
            # A learner host of its own: raise learner.threads (default 1, set for 2 cores shared
            # with actors, docs/results/throughput.md) to its cores; ~0.7 GB resident at the
            # defaults.
            # For a GPU add `nvidia.com/gpu: 1` to limits: the learner loads libtorch_cuda itself.
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              memory: 3Gi
          startupProbe:
            httpGet:
              path: /metrics
              port: metrics
            periodSeconds: 5
            failureThreshold: 60
          readinessProbe:
            httpGet:
              path: /metrics
              port: metrics
            periodSeconds: 10
          livenessProbe:
            # `launch` restarts a crashed learner itself (backoff up to 10 s): only a learner
            # whose metrics stay away for a minute is restarted by Kubernetes.
            httpGet:
              path: /metrics
              port: metrics
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 6
          volumeMounts:
            - name: config
              mountPath: /etc/pickfleet/config
              readOnly: true
            - name: tls
              mountPath: /etc/pickfleet/tls
              readOnly: true
            - name: checkpoints
              mountPath: /var/lib/pickfleet
      volumes:
        - name: config
          configMap:
            name: pickfleet-config
        - name: tls
          secret:
            secretName: pickfleet-learner-tls
            defaultMode: 0440
  volumeClaimTemplates:
    - metadata:
        name: checkpoints
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            # checkpoint.keep = 3 checkpoints of a few MB each at the defaults; room for paper sizes.
            storage: 5Gi
