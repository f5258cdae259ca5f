# Workers are busy exactly while a job runs: scale on CPU, between a floor that keeps a
# running job moving and the cluster's share.
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: fidvr-worker
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: fidvr-worker
  minReplicas: 2
  maxReplicas: 64
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
