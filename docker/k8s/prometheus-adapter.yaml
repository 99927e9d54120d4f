# Rules for the Prometheus adapter (kubernetes-sigs/prometheus-adapter) that serve the HPA's custom
# metrics (custom.metrics.k8s.io): mount as the adapter's --config, e.g. with its Helm chart's `rules.custom`.
# It assumes Prometheus scrapes the pods with `namespace` and `pod` labels (the prometheus.io annotations
# of deployment.yaml, or a PodMonitor).
apiVersion: v1
kind: ConfigMap
metadata:
  name: aden-pose-adapter-rules
  labels:
    app.kubernetes.io/name: aden-pose
data:
  config.yaml: |
    rules:
      - seriesQuery: 'aden_queue_depth{namespace!="",pod!=""}'
        resources:
          overrides:
            namespace: {resource: namespace}
            pod: {resource: pod}
        name:
          matches: "^aden_queue_depth$"
          as: "aden_queue_depth"
        metricsQuery: 'avg by (<<.GroupBy>>) (avg_over_time(<<.Series>>{<<.LabelMatchers>>}[1m]))'
      - seriesQuery: 'aden_request_duration_seconds_bucket{namespace!="",pod!=""}'
        resources:
          overrides:
            namespace: {resource: namespace}
            pod: {resource: pod}
        name:
          matches: "^aden_request_duration_seconds_bucket$"
          as: "aden_request_duration_seconds_p95"
        metricsQuery: 'histogram_quantile(0.95, sum by (le, <<.GroupBy>>) (rate(<<.Series>>{<<.LabelMatchers>>}[2m])))'
