# gRPC: a headless service, so DNS returns every ready pod and gRPC clients balance requests
# across them themselves (round_robin); a ClusterIP would pin each long-lived HTTP/2
# connection to one pod. HTTP (uploads, REST, metrics): an ordinary ClusterIP service.
apiVersion: v1
kind: Service
metadata:
  name: focusreg-grpc
  namespace: focusreg
  labels:
    app.kubernetes.io/name: focusreg
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: focusreg
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: grpc
---
apiVersion: v1
kind: Service
metadata:
  name: focusreg-http
  namespace: focusreg
  labels:
    app.kubernetes.io/name: focusreg
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: focusreg
  ports:
    - name: http
      port: 8080
      targetPort: http
