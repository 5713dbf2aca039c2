apiVersion: 1
providers:
  - name: focusreg
    folder: ""
    type: file
    disableDeletion: true
    options:
      path: /var/lib/grafana/dashboards
