# The pose service with Prometheus scraping it and Grafana showing it:
#   docker compose -f docker/compose.yaml up --build
#   REST http://localhost:8000 (the page at /), gRPC localhost:50051, Prometheus :9090, Grafana :3000
# See docker/README.md for what is and is not checked without a Docker engine.
name: aden-pose

services:
  aden:
    build:
      context: ..
      dockerfile: Dockerfile
    image: aden-pose:cpu
    ports:
      - "8000:8000"
      - "50051:50051"
    environment:
      ADEN_LOG_LEVEL: info
      # On `docker compose stop`: report not-ready for 2 s, then let in-flight requests finish within 30 s.
      ADEN_SHUTDOWN_DELAY_S: "2"
      ADEN_GRACE_PERIOD_S: "30"
    # Two CPUs of quota: the entrypoint reads it from cpu.max and sizes torch's threads to it.
    cpus: 2
    mem_limit: 4g
    # Longer than shutdown delay + grace, so the drain ends before Docker's SIGKILL.
    stop_grace_period: 40s
    restart: unless-stopped

  prometheus:
    image: prom/prometheus:v2.53.2
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.path=/prometheus
      - --storage.tsdb.retention.time=15d
    volumes:
      - ./prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - ./prometheus/rules.yml:/etc/prometheus/rules.yml:ro
      - prometheus-data:/prometheus
    ports:
      - "9090:9090"
    depends_on:
      - aden
    restart: unless-stopped

  grafana:
    image: grafana/grafana-oss:11.2.0
    environment:
      GF_SECURITY_ADMIN_PASSWORD: ${GRAFANA_ADMIN_PASSWORD:-admin}
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/aden-pose.json
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/dashboards:/var/lib/grafana/dashboards:ro
      - grafana-data:/var/lib/grafana
    ports:
      - "3000:3000"
    depends_on:
      - prometheus
    restart: unless-stopped

volumes:
  prometheus-data:
  grafana-data:
