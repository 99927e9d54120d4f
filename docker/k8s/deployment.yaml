# The pose service: 2+ replicas, probes on the health endpoints, a drain that ends before the kill.
# terminationGracePeriodSeconds (45) > ADEN_SHUTDOWN_DELAY_S (5) + ADEN_GRACE_PERIOD_S (30): on SIGTERM the
# pod reports not-ready for 5 s (endpoints are removed), then in-flight requests get 30 s (tests/deploy checks).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: aden-pose
  labels:
    app.kubernetes.io/name: aden-pose
    app.kubernetes.io/component: server
spec:
  replicas: 2
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: aden-pose
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 0
      maxSurge: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: aden-pose
        app.kubernetes.io/component: server
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8000"
        prometheus.io/path: /metrics
    spec:
      terminationGracePeriodSeconds: 45
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: aden
          image: aden-pose:0.1.0
          imagePullPolicy: IfNotPresent
          args: ["aden", "serve"]
          ports:
            - name: http
              containerPort: 8000
              protocol: TCP
            - name: grpc
              containerPort: 50051
              protocol: TCP
          env:
            - name: ADEN_SHUTDOWN_DELAY_S
              value: "5"
            - name: ADEN_GRACE_PERIOD_S
              value: "30"
            - name: ADEN_LOG_LEVEL
              value: info
          # CPU request = limit: a Guaranteed pod; the entrypoint sizes torch's threads to this quota.
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              cpu: "2"
              memory: 3Gi
          # The model loads before the ports open: up to 2 minutes to start, then liveness takes over.
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 2
            failureThreshold: 60
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          # 200 only once warmed up; 503 while draining, so the pod leaves the Service before it stops.
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 2
            timeoutSeconds: 2
            failureThreshold: 1
            successThreshold: 1
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir:
            sizeLimit: 256Mi
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: aden-pose
