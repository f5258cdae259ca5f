apiVersion: apps/v1
kind: Deployment
metadata:
  name: fidvr-worker
  labels:
    app.kubernetes.io/name: fidvr-worker
spec:
  # Scale with `kubectl scale deployment/fidvr-worker --replicas=N` or the example HPA.
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: fidvr-worker
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxUnavailable: 25%
      maxSurge: 25%
  template:
    metadata:
      labels:
        app.kubernetes.io/name: fidvr-worker
    spec:
      # SIGTERM: the worker stops leasing, finishes its episodes (an episode takes well under
      # a second) and gives back what is left, so a rolling update loses no work.
      terminationGracePeriodSeconds: 45
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
      containers:
        - name: worker
          image: fidvr
          args:
            - worker
            - --coordinator=https://fidvr-coordinator:7070
            - --ca=/etc/fidvr/tls/ca.crt
            - --token-file=/etc/fidvr/tokens/worker-token
            # One episode per thread: keep this equal to the CPU request below.
            - --threads=4
            - --drain-timeout-s=30
          resources:
            requests:
              cpu: "4"
              memory: 2Gi
            limits:
              cpu: "4"
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: ca
              mountPath: /etc/fidvr/tls
              readOnly: true
            - name: tokens
              mountPath: /etc/fidvr/tokens
              readOnly: true
      volumes:
        # Workers get the CA only, never the coordinator's key or the job token.
        - name: ca
          secret:
            secretName: fidvr-tls
            items:
              - key: ca.crt
                path: ca.crt
        - name: tokens
          secret:
            secretName: fidvr-tokens
            items:
              - key: worker-token
                path: worker-token
