# prometheus-adapter configuration (custom.metrics.k8s.io) exposing the per-pod gauges the HPA
# reads. Merge into the adapter's config (Helm: values `rules.custom`), or mount this ConfigMap
# as its --config file.
apiVersion: v1
kind: ConfigMap
metadata:
  name: focusreg-adapter-rules
  namespace: focusreg
data:
  config.yaml: |
    rules:
      - seriesQuery: 'focusreg_inflight_requests{namespace!="",pod!=""}'
        resources:
          overrides:
            namespace: {resource: "namespace"}
            pod: {resource: "pod"}
        name:
          as: "focusreg_inflight_requests"
        metricsQuery: 'avg_over_time(focusreg_inflight_requests{<<.LabelMatchers>>}[1m])'
      - seriesQuery: 'focusreg_queue_depth{namespace!="",pod!=""}'
        resources:
          overrides:
            namespace: {resource: "namespace"}
            pod: {resource: "pod"}
        name:
          as: "focusreg_queue_depth"
        metricsQuery: 'sum by (<<.GroupBy>>) (avg_over_time(focusreg_queue_depth{<<.LabelMatchers>>}[1m]))'
