# Scrapes both focusreg replicas of deploy/docker-compose.yml (GET /metrics on the HTTP port).
global:
  scrape_interval: 5s
  evaluation_interval: 5s

scrape_configs:
  - job_name: focusreg
    metrics_path: /metrics
    static_configs:
      - targets: ["focusreg-1:8080", "focusreg-2:8080"]
