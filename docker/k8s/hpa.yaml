# Scale on the work waiting and on latency, both from the pods' own /metrics through the Prometheus
# adapter (prometheus-adapter.yaml): aden_queue_depth averaged over pods, and each pod's p95 latency.
# The HPA takes the larger of the two proposals.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: aden-pose
  labels:
    app.kubernetes.io/name: aden-pose
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: aden-pose
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Pods
      pods:
        metric:
          name: aden_queue_depth
        target:
          type: AverageValue
          averageValue: "4"
    - type: Pods
      pods:
        metric:
          name: aden_request_duration_seconds_p95
        target:
          type: AverageValue
          averageValue: 1500m
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 0
      policies:
        - type: Pods
          value: 2
          periodSeconds: 30
    scaleDown:
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 60
