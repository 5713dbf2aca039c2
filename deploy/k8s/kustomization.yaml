# kubectl apply -k deploy/k8s    (edit secret.yaml first: the PostgreSQL URL of the registry)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: focusreg
resources:
  - namespace.yaml
  - secret.yaml
  - deployment.yaml
  - services.yaml
  - pdb.yaml
  - hpa.yaml
  - servicemonitor.yaml
  - prometheus-adapter-rules.yaml
