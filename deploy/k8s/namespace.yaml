apiVersion: v1
kind: Namespace
metadata:
  name: sextant
  labels:
    app.kubernetes.io/part-of: sextant
