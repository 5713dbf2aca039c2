# Scales on registrations in flight per pod (focusreg_inflight_requests, served to the HPA by
# prometheus-adapter: prometheus-adapter-rules.yaml). With 2 workers a pod is saturated at
# about 2 scenes in flight; 4 keeps a short queue before another pod starts.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: focusreg
  namespace: focusreg
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: focusreg
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Pods
      pods:
        metric:
          name: focusreg_inflight_requests
        target:
          type: AverageValue
          averageValue: "4"
  behavior:
    scaleUp:
      stabilizationWindowSeconds: 30
      policies:
        - type: Pods
          value: 2
          periodSeconds: 60
    scaleDown:
      stabilizationWindowSeconds: 300
      policies:
        - type: Pods
          value: 1
          periodSeconds: 120
