# `kubectl apply -k deploy/k8s` applies everything; set the image with
# `kustomize edit set image maxent=REGISTRY/maxent:TAG` for a cluster that pulls from a registry
# (the manifests name maxent:0.1.0, the workspace version: `deploy/build-image.sh maxent:0.1.0`).
# Replace the token in secret.yaml first.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - secret.yaml
  - networkpolicy.yaml
  - replay.yaml
  - learner.yaml
  - actor.yaml
