apiVersion: v1
kind: Service
metadata:
  name: fidvr-coordinator
  labels:
    app.kubernetes.io/name: fidvr-coordinator
spec:
  selector:
    app.kubernetes.io/name: fidvr-coordinator
  ports:
    - name: grpc
      port: 7070
      targetPort: grpc
    - name: http
      port: 9090
      targetPort: http
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: fidvr-coordinator
  labels:
    app.kubernetes.io/name: fidvr-coordinator
spec:
  serviceName: fidvr-coordinator
  replicas: 1  # one coordinator holds the jobs; a restart resumes them from the volume
  selector:
    matchLabels:
      app.kubernetes.io/name: fidvr-coordinator
  template:
    metadata:
      labels:
        app.kubernetes.io/name: fidvr-coordinator
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9090"
        prometheus.io/path: /metrics
    spec:
      # SIGTERM checkpoints the running job; give it time to write.
      terminationGracePeriodSeconds: 60
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: coordinator
          image: fidvr
          args:
            - coordinator
            - --listen=0.0.0.0:7070
            - --http-listen=0.0.0.0:9090
            - --state-dir=/var/lib/fidvr
            - --tls-cert=/etc/fidvr/tls/tls.crt
            - --tls-key=/etc/fidvr/tls/tls.key
            - --job-token-file=/etc/fidvr/tokens/job-token
            - --worker-token-file=/etc/fidvr/tokens/worker-token
          ports:
            - name: grpc
              containerPort: 7070
            - name: http
              containerPort: 9090
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            initialDelaySeconds: 5
            periodSeconds: 10
            failureThreshold: 6
          resources:
            # The coordinator does the ES update on all its cores (the kept perturbations are
            # regenerated there); 2 cores suit a few hundred workers.
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              cpu: "4"
              memory: 4Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: state
              mountPath: /var/lib/fidvr
            - name: tls
              mountPath: /etc/fidvr/tls
              readOnly: true
            - name: tokens
              mountPath: /etc/fidvr/tokens
              readOnly: true
      volumes:
        - name: tls
          secret:
            secretName: fidvr-tls
        - name: tokens
          secret:
            secretName: fidvr-tokens
  volumeClaimTemplates:
    - metadata:
        name: state
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 10Gi
