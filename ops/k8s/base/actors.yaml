# The actors: a StatefulSet whose replicas scale the fleet (kubectl scale statefulset
# pickfleet-actor --replicas=N, N <= transport.max_actors). Pod pickfleet-actor-K is actor K:
# its ordinal is its id, stable across restarts and unique, and names its certificate actor-K
# (docs/cluster.md says why a StatefulSet rather than a Deployment).
apiVersion: v1
kind: Service
metadata:
  # The StatefulSet's governing Service (headless); actors listen on nothing but metrics.
  name: pickfleet-actor
  labels:
    app.kubernetes.io/name: pickfleet-actor
    app.kubernetes.io/part-of: pickfleet
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: pickfleet-actor
  ports:
    - name: metrics
      port: 9451
      targetPort: metrics
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: pickfleet-actor
  labels:
    app.kubernetes.io/name: pickfleet-actor
    app.kubernetes.io/part-of: pickfleet
spec:
  replicas: 2
  serviceName: pickfleet-actor
  # Start and stop all actors at once (the ordinals are for the ids, not for an order).
  podManagementPolicy: Parallel
  selector:
    matchLabels:
      app.kubernetes.io/name: pickfleet-actor
  template:
    metadata:
      labels:
        app.kubernetes.io/name: pickfleet-actor
        app.kubernetes.io/part-of: pickfleet
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9451"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      # The actor Secret holds every actor's pair (one template for all pods): this init
      # container copies only this pod's pair and the CA into `tls`, a memory-backed emptyDir, and
      # exits; the actor container mounts `tls` and never the Secret (docs/cluster.md says what
      # stays exposed).
      initContainers:
        - name: own-key
          image: pickfleet:0.1.0
          env:
            - name: ACTOR_ID
              valueFrom:
                fieldRef:
                  fieldPath: metadata.labels['apps.kubernetes.io/pod-index']
          command: ["/bin/sh", "-c"]
          args:
            - >-
              cp /etc/pickfleet/actor-keys/ca.pem
              "/etc/pickfleet/actor-keys/actor-$ACTOR_ID.pem"
              "/etc/pickfleet/actor-keys/actor-$ACTOR_ID.key" /etc/pickfleet/tls/
              && chmod 0400 "/etc/pickfleet/tls/actor-$ACTOR_ID.key"
          resources:
            requests:
              cpu: 10m
              memory: 16Mi
            limits:
              memory: 32Mi
          volumeMounts:
            - name: actor-keys
              mountPath: /etc/pickfleet/actor-keys
              readOnly: true
            - name: tls
              mountPath: /etc/pickfleet/tls
      containers:
        - name: actor
          image: pickfleet:0.1.0
          env:
            # The pod's ordinal (Kubernetes >= 1.28 labels StatefulSet pods with it).
            - name: ACTOR_ID
              valueFrom:
                fieldRef:
                  fieldPath: metadata.labels['apps.kubernetes.io/pod-index']
          # One actor per pod, supervised by `launch --role actors` (a crashed actor is restarted
          # in the pod with backoff). Actor K serves metrics on metrics.port + 1 + K: the shifted
          # metrics.port gives every pod the same port, 9451, for the probes and Prometheus.
          command: ["/bin/sh", "-c"]
          args:
            - >-
              exec pickfleet launch --role actors --actors 1 --first-id "$ACTOR_ID"
              --connect tls/pickfleet-learner:7447
              --config /etc/pickfleet/config/cluster.toml
              --set "metrics.port=$((9450 - ACTOR_ID))"
          ports:
            - name: metrics
              containerPort: 9451
          resources:
            # 4 envs (actor.envs), actor.threads = 1; ~210 MB resident (docs/results/throughput.md).
            requests:
              cpu: "1"
              memory: 256Mi
            limits:
              memory: 768Mi
          readinessProbe:
            httpGet:
              path: /metrics
              port: metrics
            initialDelaySeconds: 5
            periodSeconds: 10
          livenessProbe:
            httpGet:
              path: /metrics
              port: metrics
            initialDelaySeconds: 30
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
      volumes:
        - name: config
          configMap:
            name: pickfleet-config
        - name: actor-keys
          # Every actor's pair (actor-0 … actor-15) and ca.pem, mounted by the init container
          # only. No learner or router key reaches an actor pod.
          secret:
            secretName: pickfleet-actor-tls
            defaultMode: 0440
        - name: tls
          # This pod's pair and ca.pem (the init container's copies); {name} in the config
          # names this pod's files.
          emptyDir:
            medium: Memory
            sizeLimit: 1Mi
