apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: focusreg
  namespace: focusreg
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: focusreg
