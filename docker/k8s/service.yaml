# HTTP and gRPC on one ClusterIP Service; a headless Service for gRPC clients that balance per call
# (a ClusterIP balances connections, and one gRPC connection carries every call of a client).
apiVersion: v1
kind: Service
metadata:
  name: aden-pose
  labels:
    app.kubernetes.io/name: aden-pose
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: aden-pose
  ports:
    - name: http
      port: 8000
      targetPort: http
      protocol: TCP
      appProtocol: http
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: kubernetes.io/h2c
---
apiVersion: v1
kind: Service
metadata:
  name: aden-pose-grpc-headless
  labels:
    app.kubernetes.io/name: aden-pose
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: aden-pose
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
      appProtocol: kubernetes.io/h2c
