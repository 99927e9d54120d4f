# Voluntary disruptions (node drains, upgrades) keep at least one ready replica serving.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: aden-pose
  labels:
    app.kubernetes.io/name: aden-pose
spec:
  minAvailable: 1
  unhealthyPodEvictionPolicy: AlwaysAllow
  selector:
    matchLabels:
      app.kubernetes.io/name: aden-pose
