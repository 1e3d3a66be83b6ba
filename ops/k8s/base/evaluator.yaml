# The evaluator: the paper's metrics of the newest weights on eval.cells (`pickfleet evaluator
# --id 0`). One replica: its id, and certificate, is evaluator-0 (Recreate, so two never overlap).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: pickfleet-evaluator
  labels:
    app.kubernetes.io/name: pickfleet-evaluator
    app.kubernetes.io/part-of: pickfleet
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: pickfleet-evaluator
  template:
    metadata:
      labels:
        app.kubernetes.io/name: pickfleet-evaluator
        app.kubernetes.io/part-of: pickfleet
      annotations:
        prometheus.io/scrape: "true"
        # metrics.port + 1 + transport.max_actors + id
        prometheus.io/port: "9467"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        # The Secret's files (mode 0440) belong to this group: without it they are root's.
        fsGroup: 10001
      containers:
        - name: evaluator
          image: pickfleet:0.1.0
          command: ["pickfleet"]
          args:
            - evaluator
            - --id
            - "0"
            - --config
            - /etc/pickfleet/config/cluster.toml
            - --set
            - transport.zenoh.connect=["tls/pickfleet-learner:7447"]
          env:
            # `launch` sets it for its children; the evaluator runs without it here.
            - name: OMP_WAIT_POLICY
              value: PASSIVE
          ports:
            - name: metrics
              containerPort: 9467
          resources:
            requests:
              cpu: 500m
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
        - name: tls
          secret:
            secretName: pickfleet-evaluator-tls
            defaultMode: 0440
