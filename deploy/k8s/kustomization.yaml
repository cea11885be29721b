# `kubectl apply -k deploy/k8s` applies everything; set the image with
# `kustomize edit set image maxent=REGISTRY/maxent:TAG` for a cluster that pulls from a registry.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - replay.yaml
  - learner.yaml
  - actor.yaml
