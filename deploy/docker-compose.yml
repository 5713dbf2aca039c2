# Two focusreg replicas sharing one PostgreSQL model registry, with Prometheus and Grafana.
#   docker compose -f deploy/docker-compose.yml up --build
# gRPC: replica 1 on localhost:50051, replica 2 on localhost:50052 (HTTP 8081 / 8082);
# Prometheus on :9090, Grafana on :3000 (dashboard "focusreg").
name: focusreg

x-focusreg: &focusreg
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  image: focusreg:latest
  restart: unless-stopped
  depends_on:
    postgres:
      condition: service_healthy
  environment:
    FOCUSREG_STORE: postgres://focusreg:focusreg@postgres:5432/focusreg
    FOCUSREG_STORE_POLL_MS: "1000"
    FOCUSREG_WORKERS: "2"
    FOCUSREG_READ_TIMEOUT_S: "30"
    FOCUSREG_DRAIN_TIMEOUT_S: "20"
  stop_grace_period: 30s

services:
  focusreg-1:
    <<: *focusreg
    ports:
      - "8081:8080"
      - "50051:50051"

  focusreg-2:
    <<: *focusreg
    ports:
      - "8082:8080"
      - "50052:50051"

  postgres:
    image: postgres:15-bookworm
    restart: unless-stopped
    environment:
      POSTGRES_USER: focusreg
      POSTGRES_PASSWORD: focusreg
      POSTGRES_DB: focusreg
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "focusreg", "-d", "focusreg"]
      interval: 5s
      timeout: 3s
      retries: 20

  prometheus:
    image: prom/prometheus:v2.53.0
    restart: unless-stopped
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.retention.time=7d
    volumes:
      - ./prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
    ports:
      - "9090:9090"
    depends_on:
      - focusreg-1
      - focusreg-2

  grafana:
    image: grafana/grafana:11.1.0
    restart: unless-stopped
    environment:
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/dashboards:/var/lib/grafana/dashboards:ro
    ports:
      - "3000:3000"
    depends_on:
      - prometheus

volumes:
  pgdata:
