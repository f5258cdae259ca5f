# fidvr on Kubernetes: one coordinator (StatefulSet with a volume for checkpoints) and a
# scalable Deployment of workers. TLS material and the two tokens come from Secrets that you
# create (see deploy/k8s/README.md); the image comes from the repository's Dockerfile.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
labels:
  - pairs:
      app.kubernetes.io/part-of: fidvr
    includeSelectors: false
resources:
  - coordinator.yaml
  - workers.yaml
images:
  - name: fidvr
    newName: fidvr
    newTag: latest
