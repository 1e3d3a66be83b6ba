apiVersion: v1
kind: Namespace
metadata:
  name: pickfleet
  labels:
    app.kubernetes.io/part-of: pickfleet
