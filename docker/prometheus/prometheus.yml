# Prometheus for docker/compose.yaml: scrapes the pose service's /metrics (service/metrics.py).
global:
  scrape_interval: 5s
  evaluation_interval: 5s
  external_labels:
    deployment: aden-compose

rule_files:
  - rules.yml

scrape_configs:
  - job_name: aden
    metrics_path: /metrics
    static_configs:
      - targets: ["aden:8000"]
        labels:
          service: aden-pose
  - job_name: prometheus
    static_configs:
      - targets: ["localhost:9090"]
