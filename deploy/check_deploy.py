"""Structural checks of deploy/ that no schema validator covers here (run by validate.sh).

* docker-compose.yml: two focusreg replicas on one PostgreSQL store, every service has an
  image or a build, bind-mounted files exist, depends_on names services;
* prometheus.yml scrapes the compose replicas on their HTTP port;
* Grafana provisioning points at the dashboard folder; the dashboard is valid JSON;
* ServiceMonitor / Kustomization (CRD-like kinds): required fields, files listed exist;
* every focusreg_* metric named by the dashboard, the HPA and the adapter rules is exported by
  src/service/metrics.rs (histograms as _bucket/_sum/_count).
"""
import json
import pathlib
import re
import sys

import yaml

ROOT = pathlib.Path(__file__).resolve().parent.parent
DEPLOY = ROOT / "deploy"
errors = []


def check(cond, msg):
    if not cond:
        errors.append(msg)


def load(p):
    with open(p) as f:
        return list(yaml.safe_load_all(f))


# --- compose ---
compose = load(DEPLOY / "docker-compose.yml")[0]
services = compose.get("services", {})
for name, svc in services.items():
    check("image" in svc or "build" in svc, f"compose: {name} has neither image nor build")
    deps = svc.get("depends_on", {})
    for d in deps if isinstance(deps, (list, dict)) else []:
        check(d in services, f"compose: {name} depends on unknown service {d}")
    for v in svc.get("volumes", []):
        src = v.split(":")[0]
        if src.startswith("."):
            check((DEPLOY / src).exists(), f"compose: {name} mounts missing {src}")
    build = svc.get("build")
    if isinstance(build, dict):
        check((DEPLOY / build["context"] / build["dockerfile"]).is_file(), f"compose: {name} Dockerfile missing")
replicas = [n for n, s in services.items() if "build" in s and s.get("environment", {}).get("FOCUSREG_STORE")]
check(len(replicas) >= 2, f"compose: expected >= 2 focusreg replicas on a shared store, got {replicas}")
stores = {services[n]["environment"]["FOCUSREG_STORE"] for n in replicas}
check(len(stores) == 1 and next(iter(stores)).startswith("postgres://"), f"compose: replicas must share one store: {stores}")
for want in ("postgres", "prometheus", "grafana"):
    check(want in services, f"compose: no {want} service")

# --- prometheus ---
prom = load(DEPLOY / "prometheus/prometheus.yml")[0]
targets = [t for job in prom["scrape_configs"] for sc in job.get("static_configs", []) for t in sc["targets"]]
for r in replicas:
    check(f"{r}:8080" in targets, f"prometheus: {r}:8080 not scraped")

# --- grafana ---
prov = load(DEPLOY / "grafana/provisioning/dashboards/focusreg.yml")[0]
check(prov["providers"][0]["options"]["path"] == "/var/lib/grafana/dashboards", "grafana: provider path")
ds = load(DEPLOY / "grafana/provisioning/datasources/prometheus.yml")[0]
ds_uid = ds["datasources"][0]["uid"]
dash = json.loads((DEPLOY / "grafana/dashboards/focusreg.json").read_text())
exprs = []
for p in dash["panels"]:
    check(p.get("datasource", {}).get("uid") == ds_uid, f"grafana: panel {p['title']} datasource")
    exprs += [t["expr"] for t in p["targets"]]
titles = " ".join(p["title"].lower() for p in dash["panels"])
for want in ("latency", "throughput", "queue depth", "cpu", "errors"):
    check(want in titles, f"grafana: no {want} panel")

# --- k8s CRD-like kinds and the kustomization ---
k8s = DEPLOY / "k8s"
kust = load(k8s / "kustomization.yaml")[0]
for r in kust["resources"]:
    check((k8s / r).is_file(), f"kustomization: {r} missing")
sm = load(k8s / "servicemonitor.yaml")[0]
check(sm["apiVersion"] == "monitoring.coreos.com/v1" and sm["kind"] == "ServiceMonitor", "servicemonitor: kind")
check(all("port" in e and e.get("path") == "/metrics" for e in sm["spec"]["endpoints"]), "servicemonitor: endpoints")
svc_ports = {p["name"] for d in load(k8s / "services.yaml") for p in d["spec"]["ports"]}
check(all(e["port"] in svc_ports for e in sm["spec"]["endpoints"]), "servicemonitor: port not in services")
dep = load(k8s / "deployment.yaml")[0]
c = dep["spec"]["template"]["spec"]["containers"][0]
check(c["readinessProbe"]["httpGet"]["path"] == "/readyz", "deployment: readiness on /readyz")
check(c["livenessProbe"]["httpGet"]["path"] == "/healthz", "deployment: liveness on /healthz")
check("preStop" in c.get("lifecycle", {}), "deployment: preStop")
check("requests" in c.get("resources", {}), "deployment: resource requests")
hpa = load(k8s / "hpa.yaml")[0]
hpa_metrics = [m["pods"]["metric"]["name"] for m in hpa["spec"]["metrics"] if m["type"] == "Pods"]
adapter = yaml.safe_load(load(k8s / "prometheus-adapter-rules.yaml")[0]["data"]["config.yaml"])
served = {r["name"]["as"] for r in adapter["rules"]}
for m in hpa_metrics:
    check(m in served, f"hpa: {m} is not served by the adapter rules")
exprs += [r["seriesQuery"] + " " + r["metricsQuery"] for r in adapter["rules"]]

# --- metric names ---
src = (ROOT / "src/service/metrics.rs").read_text()
exported = set(re.findall(r'(?:counter|gauge|histogram)!\(\s*"(focusreg_[a-z_]+)"', src))
histograms = set(re.findall(r'histogram!\(\s*"(focusreg_[a-z_]+)"', src))
check(exported, "metrics.rs: no metric names found")
known = set(exported)
for h in histograms:
    known |= {h + "_bucket", h + "_sum", h + "_count"}
for e in exprs + hpa_metrics:
    for name in re.findall(r"focusreg_[a-z_]+", e):
        check(name in known, f"metric {name} (in {e!r}) is not exported by src/service/metrics.rs")

if errors:
    print("\n".join("deploy check: " + e for e in errors))
    sys.exit(1)
print(f"deploy check: compose ({len(services)} services), prometheus, grafana ({len(dash['panels'])} panels), "
      f"CRDs, {len(known)} metric names: ok")
