# Recording rules (fleet percentiles from the histograms) and alerts for the pose service.
# Checked by `promtool check rules` in tests/deploy and evaluated by a real Prometheus in tests/service.
groups:
  - name: aden-latency
    interval: 5s
    rules:
      - record: aden:request_duration_seconds:p50
        expr: histogram_quantile(0.50, sum by (le, transport) (rate(aden_request_duration_seconds_bucket[1m])))
      - record: aden:request_duration_seconds:p95
        expr: histogram_quantile(0.95, sum by (le, transport) (rate(aden_request_duration_seconds_bucket[1m])))
      - record: aden:request_duration_seconds:p99
        expr: histogram_quantile(0.99, sum by (le, transport) (rate(aden_request_duration_seconds_bucket[1m])))
      - record: aden:requests:rate1m
        expr: sum by (transport, code) (rate(aden_requests_total[1m]))
      - record: aden:batch_images:mean1m
        expr: sum(rate(aden_batch_images_sum[1m])) / sum(rate(aden_batch_images_count[1m]))
  - name: aden-alerts
    rules:
      - alert: AdenDown
        expr: up{job="aden"} == 0
        for: 1m
        labels:
          severity: critical
        annotations:
          summary: "pose service {{ $labels.instance }} is not scraped"
      - alert: AdenHighP99Latency
        expr: aden:request_duration_seconds:p99 > 5
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "p99 latency over {{ $labels.transport }} is {{ $value | humanizeDuration }}"
      - alert: AdenOverloaded
        expr: sum(rate(aden_requests_total{code=~"429|RESOURCE_EXHAUSTED"}[5m])) > 0.1
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "the pose service refuses requests (queue full): add replicas"
      - alert: AdenErrors
        expr: sum(rate(aden_requests_total{code=~"5..|INTERNAL|UNKNOWN"}[5m])) / sum(rate(aden_requests_total[5m])) > 0.05
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "more than 5% of pose requests fail on the server"
