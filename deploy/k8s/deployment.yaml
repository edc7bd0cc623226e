# Stateless replicas: every pod loads the whole model store and batches on its own.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: sextant
  labels:
    app.kubernetes.io/name: sextant
    app.kubernetes.io/component: api
spec:
  # No "replicas": the HorizontalPodAutoscaler owns the count (an applied value would
  # reset it on every `kubectl apply`).
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: sextant
      app.kubernetes.io/component: api
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: sextant
        app.kubernetes.io/component: api
    spec:
      automountServiceAccountToken: false
      # preStop sleep (endpoints drain) + the service's own shutdown grace
      # (SEXTANT_SHUTDOWN_GRACE_S) must fit in here.
      terminationGracePeriodSeconds: 30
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
              app.kubernetes.io/name: sextant
              app.kubernetes.io/component: api
      containers:
        - name: sextant
          image: sextant:0.1.0
          imagePullPolicy: IfNotPresent
          ports:
            - name: http
              containerPort: 8080
              protocol: TCP
          env:
            - name: SEXTANT_HOST
              value: "0.0.0.0"
            - name: SEXTANT_PORT
              value: "8080"
            - name: SEXTANT_STORE
              value: /app/model_store
            - name: SEXTANT_SHUTDOWN_GRACE_S
              value: "15"
            - name: SEXTANT_LOG_LEVEL
              value: info
          # onnxruntime threads = ceil(limits.cpu), read from the cgroup by the service.
          resources:
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              cpu: "2"
              memory: 4Gi  # the bundled store (11 models): ~2.7 GB resident after the warm-up
          startupProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 2
            failureThreshold: 60
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 3
            failureThreshold: 2
            successThreshold: 1
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          lifecycle:
            preStop:
              # Keep serving while the endpoint removal reaches every proxy, then SIGTERM
              # starts the service's drain.
              exec:
                command: ["sleep", "5"]
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
