# An example overlay: its own namespace, a registry image, eight workers of 8 cores, and a
# HorizontalPodAutoscaler. Copy it and change what differs on your cluster.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: fidvr
resources:
  - namespace.yaml
  - ../../base
  - worker-hpa.yaml
images:
  - name: fidvr
    newName: registry.example.com/fidvr
    newTag: "0.1.0"
replicas:
  - name: fidvr-worker
    count: 8
patches:
  - target:
      kind: Deployment
      name: fidvr-worker
    patch: |-
      - op: replace
        path: /spec/template/spec/containers/0/args/4
        value: --threads=8
      - op: replace
        path: /spec/template/spec/containers/0/resources
        value:
          requests: {cpu: "8", memory: 4Gi}
          limits: {cpu: "8", memory: 4Gi}
