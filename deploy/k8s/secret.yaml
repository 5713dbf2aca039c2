# The shared model registry: every replica reads and writes models here (see deploy/README.md).
apiVersion: v1
kind: Secret
metadata:
  name: focusreg-store
  namespace: focusreg
type: Opaque
stringData:
  url: postgres://focusreg:CHANGE-ME@postgres.focusreg.svc:5432/focusreg
