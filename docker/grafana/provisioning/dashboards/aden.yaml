# Loads every dashboard JSON under /var/lib/grafana/dashboards (docker/grafana/dashboards).
apiVersion: 1
providers:
  - name: aden
    folder: ADen
    type: file
    disableDeletion: true
    allowUiUpdates: false
    options:
      path: /var/lib/grafana/dashboards
