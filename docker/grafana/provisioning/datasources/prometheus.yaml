# The compose Prometheus, provisioned with a fixed uid that the dashboard refers to.
apiVersion: 1
datasources:
  - name: Prometheus
    uid: aden-prometheus
    type: prometheus
    access: proxy
    url: http://prometheus:9090
    isDefault: true
    jsonData:
      timeInterval: 5s
