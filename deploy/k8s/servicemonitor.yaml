# Prometheus Operator: scrape /metrics of every pod behind focusreg-http.
apiVersion: monitoring.coreos.com/v1
kind: ServiceMonitor
metadata:
  name: focusreg
  namespace: focusreg
  labels:
    app.kubernetes.io/name: focusreg
spec:
  selector:
    matchLabels:
      app.kubernetes.io/name: focusreg
  endpoints:
    - port: http
      path: /metrics
      interval: 15s
