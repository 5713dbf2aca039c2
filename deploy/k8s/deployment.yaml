apiVersion: apps/v1
kind: Deployment
metadata:
  name: focusreg
  namespace: focusreg
  labels:
    app.kubernetes.io/name: focusreg
spec:
  replicas: 2
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: focusreg
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: focusreg
    spec:
      # preStop sleep (10 s) + the server's own drain (FOCUSREG_DRAIN_TIMEOUT_S, 20 s) + slack.
      terminationGracePeriodSeconds: 40
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: focusreg
      containers:
        - name: focusreg
          image: focusreg:latest
          imagePullPolicy: IfNotPresent
          args: ["serve"]
          ports:
            - name: http
              containerPort: 8080
            - name: grpc
              containerPort: 50051
          env:
            - name: FOCUSREG_STORE
              valueFrom:
                secretKeyRef:
                  name: focusreg-store
                  key: url
            - name: FOCUSREG_STORE_POLL_MS
              value: "1000"
            - name: FOCUSREG_WORKERS
              value: "2"
            - name: FOCUSREG_READ_TIMEOUT_S
              value: "30"
            - name: FOCUSREG_MAX_CONCURRENT_REQUESTS
              value: "32"
            - name: FOCUSREG_DRAIN_TIMEOUT_S
              value: "20"
          # Readiness: off while starting (registry load, warm-up) and while draining, so the
          # endpoints (and DNS of the headless service) drop the pod before it stops.
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 2
            failureThreshold: 1
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 2
            failureThreshold: 60
          lifecycle:
            # Keep serving while endpoint removal reaches clients and proxies; then SIGTERM
            # makes the server refuse new work and finish what it has (graceful drain).
            preStop:
              exec:
                command: ["sleep", "10"]
          resources:
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              cpu: "4"
              memory: 4Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /var/lib/focusreg
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: data
          emptyDir: {}
        - name: tmp
          emptyDir: {}
