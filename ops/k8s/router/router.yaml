# zenohd, the fleet's router: everyone connects to tls/pickfleet-router:7447 (its certificate
# names that host: make-certs.sh).
apiVersion: v1
kind: Service
metadata:
  name: pickfleet-router
  labels:
    app.kubernetes.io/name: pickfleet-router
    app.kubernetes.io/part-of: pickfleet
spec:
  selector:
    app.kubernetes.io/name: pickfleet-router
  ports:
    - name: zenoh
      port: 7447
      targetPort: zenoh
      protocol: TCP
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: pickfleet-router
  labels:
    app.kubernetes.io/name: pickfleet-router
    app.kubernetes.io/part-of: pickfleet
spec:
  # One router: during an update the old one stops before the new one starts, so no two routers
  # ever split the fleet between them.
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: pickfleet-router
  template:
    metadata:
      labels:
        app.kubernetes.io/name: pickfleet-router
        app.kubernetes.io/part-of: pickfleet
    spec:
      containers:
        - name: zenohd
          # The zenoh version pickfleet links (Cargo.lock); the image's entrypoint runs zenohd ARGS.
          image: eclipse/zenoh:1.10.2
          args: ["--config", "/etc/zenohd/zenohd.json5"]
          ports:
            - name: zenoh
              containerPort: 7447
          resources:
            requests:
              cpu: 250m
              memory: 64Mi
            limits:
              memory: 512Mi
          readinessProbe:
            tcpSocket:
              port: zenoh
            periodSeconds: 10
          livenessProbe:
            tcpSocket:
              port: zenoh
            initialDelaySeconds: 10
            periodSeconds: 10
            failureThreshold: 6
          volumeMounts:
            - name: config
              mountPath: /etc/zenohd
              readOnly: true
            - name: tls
              mountPath: /etc/pickfleet/tls
              readOnly: true
      volumes:
        - name: config
          configMap:
            name: pickfleet-zenohd
        - name: tls
          secret:
            secretName: pickfleet-router-tls
            # zenohd runs as root in its image: the key needs no group or world bits.
            defaultMode: 0400
---
# The router admits only the fleet's pods (label app.kubernetes.io/part-of: pickfleet, in this
# namespace; ../base/network-policy.yaml has the rest).
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: pickfleet-router
  labels:
    app.kubernetes.io/part-of: pickfleet
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: pickfleet-router
  policyTypes: [Ingress]
  ingress:
    - from:
        - podSelector:
            matchLabels:
              app.kubernetes.io/part-of: pickfleet
      ports:
        - port: zenoh
          protocol: TCP
